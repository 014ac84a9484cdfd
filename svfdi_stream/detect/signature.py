"""The nominal signature: configuration, reference, statistics, calibrated thresholds, fault directions.

Learning (:meth:`Signature.learn`) from one or more nominal segments (n_i × p arrays):

1. configuration: given, or chosen by :func:`svfdi_stream.detect.autoconfig.auto_configure`;
2. reference: per-channel standardisation and (subspace) the CVA weights and nominal subspaces U0, V0, U0⊥
   from the correlation Hankel pooled over all nominal data;
3. statistics by cross-fitting: the windows are split in two contiguous folds (a gap of one window
   span between them so no sample is in both); mean μ and covariance Σ are fitted on one fold and the
   statistics computed on the other, both ways; the thresholds are calibrated only on these held-out
   statistics. The stored μ, Σ are then fitted on all windows. Σ is shrunk towards its diagonal with the
   Ledoit-Wolf intensity computed for the *effective* number of windows n_eff = n · hop / span (the
   windows overlap);
4. thresholds (omnibus T², directional GLR, and a CUSUM: per direction on the standardised projections
   when there are directions, else over T²; the target rate is shared among them): a tail model per
   statistic (a generalised Pareto fit, shape ≥ 0, to the held-out values above their 80 % quantile, or a
   moment-matched scaled χ² when too few), the extremal index θ (exceedance clusters per exceedance, from
   the held-out sequence) and the windows per hour give the threshold with
   P(exceed) = F_s / (windows per hour · θ) for the share F_s of ``false_alarms_per_hour`` of statistic s;
5. fault directions (model or labelled recordings), their detectability and isolability; for the subspace
   feature also modal directions (:mod:`svfdi_stream.detect.modal`, model-free);
6. version 2: with fault directions (else the modal ones) the omnibus T² keeps a fifth of the false-alarm
   budget and the accumulated GLR (:mod:`svfdi_stream.detect.accumulate`) the rest, both calibrated on the
   held-out windows and on the same surrogate nominal hours (declustered peaks over threshold, an upper
   confidence bound over resamples of the hours: :mod:`svfdi_stream.detect.calibration`); the per-window
   GLR and CUSUM of step 4 remain for ``test="window"`` and for signatures without any directions; the
   diagnostics say how long a 5 % drift (a 1 % frequency shift) would take to detect, and warn above 5 min.

The file is JSON with ``"format": "svfdi-signature"`` and a ``"version"``; newer versions and foreign files
are refused with :class:`~svfdi_stream.errors.SignatureError` naming the file.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats as _st

from svfdi_stream.detect import signature_schema
from svfdi_stream.detect.accumulate import power_diagnostics, whitening
from svfdi_stream.detect.autoconfig import Config, auto_configure
from svfdi_stream.detect.calibration import (
    UPPER,
    calibrate_accumulated,
    calibrate_threshold,
    long_null,
    memory_warning,
    mode_memory,
    surrogate_features,
)
from svfdi_stream.detect.comparator import Cusum, DirectionalCusum, quadratic_form
from svfdi_stream.detect.features import (
    Decimator,
    SingularValueFeature,
    SubspaceFeature,
    SubspaceReference,
    fit_subspace_reference,
)
from svfdi_stream.detect.isolation import (
    Directions,
    detectability,
    isolability,
    labelled_directions,
    model_directions,
)
from svfdi_stream.detect.modal import ModalDirections, modal_directions, modal_groups
from svfdi_stream.detect.nuisance import ConditionWindows, NominalVariation
from svfdi_stream.errors import ConfigError, DataError, SignatureError

FORMAT = "svfdi-signature"
VERSION = 2  # 2: accumulated GLR, modal directions ("modal"); version-1 files are still read
DEFAULT_FALSE_ALARMS_PER_HOUR = 1.0 / 24.0
DEFAULT_SURROGATE_HOURS = 24.0
WARN_DETECT_S = 300.0  # learn warns when a 5 % change would take longer than this to detect
PROCESS_CUSUM_CAP = 1.0  # the process feature's CUSUM is held at most at its threshold
CUSUM_K = 2.0  # allowance of the directional CUSUM, in held-out standard deviations of a projection

__all__ = ["Signature", "FORMAT", "VERSION", "calibrate_threshold", "shrunk_covariance"]


def _arr(v: Any) -> Any:
    return v.tolist() if isinstance(v, np.ndarray) else v


def shrunk_covariance(X: np.ndarray, n_eff: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Mean, covariance shrunk towards its diagonal (Ledoit-Wolf intensity for n_eff samples), intensity."""
    n, d = X.shape
    mu = X.mean(axis=0)
    E = X - mu
    S = E.T @ E / n
    T = np.diag(np.diag(S))
    # Ledoit-Wolf: λ = Σ var(s_ij) / Σ (s_ij - t_ij)², var(s_ij) ≈ mean((e_i e_j - s_ij)²) / n_eff
    var = ((E ** 2).T @ (E ** 2) / n - S ** 2) / max(n_eff, 1.0)
    off = ~np.eye(d, dtype=bool)
    num = float(var[off].sum())
    den = float(((S - T) ** 2)[off].sum())
    lam = 1.0 if den <= 0 else float(np.clip(num / den, 0.0, 1.0))
    C = (1 - lam) * S + lam * T
    floor = 1e-12 * max(float(np.trace(C)) / d, 1e-300)
    C = C + floor * np.eye(d)
    return mu, C, lam


@dataclass
class Signature:
    """A learned nominal signature (see the module docstring)."""

    config: Config
    channels: tuple[str, ...]
    reference: dict[str, Any]
    stats: dict[str, Any]
    thresholds: dict[str, Any]
    directions: Directions | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    variation: NominalVariation | None = None  # nominal variation model (conditions, nuisance subspace)
    modal: ModalDirections | None = None
    _text: str | None = field(default=None, repr=False, compare=False)

    # ------------------------------------------------------------------ features
    def make_feature(self):
        """A fresh streaming feature extractor of this signature's configuration."""
        return _make_feature(self.config, len(self.monitored), self.reference)

    @property
    def conditions(self) -> tuple[str, ...]:
        """Condition channels: read with the outputs, explain nominal variation, not monitored themselves."""
        return () if self.variation is None else self.variation.conditions

    @property
    def monitored(self) -> tuple[str, ...]:
        return tuple(c for c in self.channels if c not in self.conditions)

    def split_columns(self) -> tuple[np.ndarray, np.ndarray]:
        """Column indices of the monitored and the condition channels in the recording's order."""
        cond = set(self.conditions)
        return (np.array([i for i, c in enumerate(self.channels) if c not in cond], np.int64),
                np.array([self.channels.index(c) for c in self.conditions], np.int64))

    @property
    def parameters(self) -> tuple[str, ...]:
        return () if self.directions is None else self.directions.parameters

    @property
    def precision(self) -> np.ndarray:
        """Σ⁻¹, with the directions of nominal variation profiled out when the signature has them."""
        if not hasattr(self, "_precision"):
            P = np.linalg.inv(np.asarray(self.stats["covariance"], float))
            self._precision = P if self.variation is None else self.variation.precision(P)
        return self._precision

    def check_channels(self, channels: Sequence[str], *, file: str | None = None) -> None:
        """Refuse data whose channel names or order differ from the signature's."""
        got = tuple(channels)
        if got != self.channels:
            raise SignatureError(f"recording channels {', '.join(got)} differ from the signature's "
                                 f"{', '.join(self.channels)}", file=file, field="channels")

    # ------------------------------------------------------------------ learning
    @classmethod
    def learn(cls, nominal: Sequence[np.ndarray] | np.ndarray, *, rate_hz: float, channels: Sequence[str],
              config: Config | None = None, feature: str = "auto", decimate: int | None = None,
              rows: int | None = None, cols: int | None = None, rank: int | None = None, hop: int | None = None,
              normalise: str = "energy", false_alarms_per_hour: float = DEFAULT_FALSE_ALARMS_PER_HOUR, model=None,
              model_options: dict | None = None, fault_recordings: Sequence[tuple[str, float, np.ndarray, str]] = (),
              sources: Sequence[dict] = (), command: str = "", conditions: Sequence[str] = (),
              nominal_variation: bool = True, test: str = "accumulated",
              surrogate_hours: float = DEFAULT_SURROGATE_HOURS, modal_isolation: bool = True,
              reject_conditions: bool = True, modal_shapes: bool | None = None) -> Signature:
        """Learn a signature from nominal segments.

        Parameters
        ----------
        nominal : (n, p) array or list of them (separate recordings; windows never span two)
        rate_hz : float, input sample rate
        channels : channel names, in column order
        config : Config, optional; otherwise chosen from the data with the given overrides
        feature, decimate, rows, cols, rank, hop, normalise : overrides of the auto-configuration
        false_alarms_per_hour : target false-alarm rate of the calibrated thresholds
        model : a :class:`~svfdi_stream.models.plants.Plant` for model fault directions, optional
        model_options : keyword arguments of :func:`~svfdi_stream.detect.isolation.model_directions`
        fault_recordings : [(parameter, relative drift, y, source name)] labelled recordings, optional
        sources : provenance entries ({"file", "sha256", ...}) of the nominal data
        conditions : names among ``channels`` of measured conditions (not monitored; the reference becomes a
            function of them, see :mod:`svfdi_stream.detect.nuisance`)
        nominal_variation : learn the directions of slow nominal variation and test only what they cannot
            explain (the nominal data should span the conditions; nothing changes when none is found)
        test : "accumulated" (the GLR accumulated since a candidate onset, see
            :mod:`svfdi_stream.detect.accumulate`, when there are fault or modal directions) or "window"
            (per-window GLR and CUSUM, the version-1 tests)
        surrogate_hours : hours of surrogate nominal data the accumulated test is calibrated on
        modal_isolation : identify the modes and learn modal directions (subspace feature)
        modal_shapes : the modal directions include the mode-shape directions; default: when nominal variation
            is rejected (its directions take most of the frequency directions' power, see
            :mod:`svfdi_stream.detect.modal`; without rejection the shapes' extra hypotheses raise the
            threshold more than they add: chain4, 1 h, 100 Hz: 58 instead of 23, a 1 % shift of mode 4 then
            found in more than 668 s instead of 417 s)
        reject_conditions : with ``conditions``, also reject the directions the condition moves the
            reference along (a guard against extrapolating the fit; costs the power a fault has along them)
        """
        segs = [np.asarray(nominal, float)] if isinstance(nominal, np.ndarray) else [np.asarray(s, float)
                                                                                   for s in nominal]
        p = len(channels)
        for s in segs:
            if s.ndim != 2 or s.shape[1] != p:
                raise DataError(f"nominal data must be (n, {p}) arrays, got {s.shape}")
            if not np.all(np.isfinite(s)):
                raise DataError("nominal data contain NaN or infinity")
        if not false_alarms_per_hour > 0:
            raise ConfigError("false alarms per hour must be positive", field="--false-alarms-per-hour")
        if not surrogate_hours >= 0:
            raise ConfigError(f"surrogate hours must be 0 or more, got {surrogate_hours}", field="--surrogate-hours")
        conditions = tuple(conditions)
        missing = [c for c in conditions if c not in channels]
        if missing or len(set(conditions)) != len(conditions) or len(conditions) >= p:
            raise ConfigError(f"condition channels {', '.join(conditions)} must be distinct channels of the "
                              f"recording ({', '.join(channels)}), leaving at least one to monitor",
                              field="--condition")
        mon = [i for i, c in enumerate(channels) if c not in conditions]
        cix = [list(channels).index(c) for c in conditions]
        csegs = [s[:, cix] for s in segs]
        segs = [s[:, mon] for s in segs]
        fault_recordings = [(a, b, np.asarray(y, float)[:, mon], c) for a, b, y, c in fault_recordings]
        p = len(mon)
        if all(np.all(seg == seg[:1]) for seg in segs if len(seg)):
            raise DataError("every channel is constant in the nominal data: nothing varies to learn from",
                            field="channels")
        if config is None:
            config = auto_configure(segs, rate_hz=rate_hz, feature=feature, decimate=decimate, rows=rows,
                                    cols=cols, rank=rank, hop=hop, normalise=normalise)
        cfg = config
        if any(s.shape[0] // cfg.decimate < cfg.span for s in segs):
            keep = [s.shape[0] // cfg.decimate >= cfg.span for s in segs]
            segs = [s for s, k in zip(segs, keep, strict=True) if k]
            csegs = [s for s, k in zip(csegs, keep, strict=True) if k]
            if not segs:
                raise DataError(f"every nominal segment is shorter than one window ({cfg.window_s:g} s)")

        # 2. reference
        dec = [Decimator(channels=p, factor=cfg.decimate).update(s)[0] for s in segs]
        if cfg.feature == "subspace":
            ref = fit_subspace_reference(dec, rows=cfg.rows, rank=cfg.rank)
            reference = {"kind": "subspace", **ref.to_json()}
        elif cfg.feature == "process":
            from svfdi_stream.detect.process import fit_process_reference

            reference = {"kind": "process", **fit_process_reference(dec, rows=cfg.rows, rank=cfg.rank).to_json()}
        else:
            x = np.vstack(dec)
            sc = x.std(axis=0)
            reference = {"kind": "sv", "mean": x.mean(axis=0).tolist(),
                         "scale": np.where(sc > 0, sc, 1.0).tolist()}

        def make():
            return _make_feature(cfg, p, reference)

        def make_learning():  # what learning reads of a window is its feature and pool vector only
            f = make()
            f.skip_hankel_sigma()
            f.skip_trend()
            return f

        feats, pool_list, ends = [], [], []
        for s in segs:
            f = make_learning()
            feats.append(f.update(s))
            pool_list.append(f.pool)
            ends.append(f.end_index)
        pools = np.vstack(pool_list)
        run = max(1, int(np.ceil(cfg.span / cfg.hop)))
        variation, nv_note = None, None
        if conditions or nominal_variation:
            cw = [ConditionWindows(channels=len(conditions), span=cfg.span * cfg.decimate).update(c, e)
                  for c, e in zip(csegs, ends, strict=True)] if conditions else None
            variation = NominalVariation.fit(feats, conditions=cw, names=conditions, run=run, hop_s=cfg.hop_s,
                                             subspace=nominal_variation, reject_conditions=reject_conditions)
            if conditions:
                feats = [f - variation.offset(c) for f, c in zip(feats, cw, strict=True)]
            nv_note = variation.describe()
            if not variation.active:
                variation = None
        X = np.vstack(feats)
        n = X.shape[0]
        if n < 8:
            raise DataError(f"the nominal data give only {n} windows of {cfg.window_s:g} s: need at least 8")
        n_eff = n / run

        # 3. cross-fitting: two contiguous folds with a gap of one window span
        order = np.arange(n)
        half = n // 2
        folds = [order[:max(1, half - run // 2)], order[min(n - 1, half + (run + 1) // 2):]]
        if len(folds[1]) < 4 or len(folds[0]) < 4:
            folds = [order[:half], order[half:]]
        d = X.shape[1]
        directions = None
        mu, C, lam = shrunk_covariance(X, n_eff)
        P = np.linalg.inv(C)
        if variation is not None:
            P = variation.precision(P)
        # fault directions need the reference only (not μ, Σ)
        nominal_pooled = make().from_pooled(pools.mean(axis=0))
        if fault_recordings:
            directions = labelled_directions(make_learning, (X, pools), fault_recordings)
        elif model is not None:
            opts = dict(model_options or {})
            directions = model_directions(make_learning, model, rate_hz=cfg.rate_hz, **opts)
        if directions is not None and directions.J.shape[0] != d:
            raise ConfigError("fault directions do not match the feature dimension", field="--model")

        modal, modal_note = None, ""
        if cfg.feature == "subspace" and modal_isolation:
            try:
                modal = modal_directions(make(), dec, pools, dt=cfg.decimate / cfg.rate_hz,
                                         shapes=variation is not None if modal_shapes is None else modal_shapes)
            except (DataError, np.linalg.LinAlgError) as err:
                modal_note = f"no modal directions: {err}"
        # hypotheses of the accumulated test: each parameter direction, else the modal subspace and each mode
        Jh, groups = None, []
        if directions is not None:
            Jh, groups = directions.J, [[j] for j in range(directions.J.shape[1])]
        elif modal is not None:
            Jh = modal.J
            groups = modal_groups(modal)
        accumulated = test == "accumulated" and Jh is not None
        if test not in ("accumulated", "window"):
            raise ConfigError(f"test must be accumulated or window, got {test!r}", field="test")

        held: dict[str, list[np.ndarray]] = {"omnibus": [], "glr": [], "z": [], "w": []}
        for k in (0, 1):
            fit, test_idx = folds[k], folds[1 - k]
            mu_k, C_k, _ = shrunk_covariance(X[fit], len(fit) / run)
            P_k = np.linalg.inv(C_k)
            if variation is not None:
                P_k = variation.precision(P_k)
            E = X[test_idx] - mu_k
            # split held-out windows into their contiguous runs (segments)
            held["omnibus"].append(quadratic_form(E, P_k))
            if accumulated:
                held["w"].append(E @ whitening(Jh, P_k, groups))
            elif directions is not None:
                PJ = P_k @ directions.J
                info = np.einsum("dq,dq->q", directions.J, PJ)
                a = E @ PJ
                held["glr"].append((a * a / info).max(axis=1))
                held["z"].append(a / np.sqrt(info))
        windows_per_hour = 3600.0 / cfg.hop_s
        if accumulated:
            shares = {"omnibus": 0.2, "accumulated": 0.8}
        else:
            shares = {"omnibus": 0.25, "glr": 0.5, "cusum": 0.25} if directions is not None else \
                {"omnibus": 0.5, "cusum": 0.5}
        thresholds: dict[str, Any] = {"false_alarms_per_hour": float(false_alarms_per_hour),
                                      "windows_per_hour": windows_per_hour,
                                      "method": "cross-fitted: two contiguous folds, statistics of each fold "
                                                "under the mean and covariance fitted on the other",
                                      "tests": {}}
        sur_x: list[np.ndarray] = []
        if accumulated and not conditions:
            # surrogates of the monitored channels alone would lose their relation to measured conditions
            sur_x = surrogate_features(make_feature=make_learning, segments=segs, hours=surrogate_hours,
                                       hop_s=cfg.hop_s, rate_hz=cfg.rate_hz)
        for name in ("omnibus", "glr"):
            if name not in shares:
                continue
            seqs = held[name]
            if name == "omnibus" and sur_x:  # the omnibus T² also on the surrogate hours
                seqs = seqs + [quadratic_form(x - mu, P) for x in sur_x]
            # the per-window tail with an extremal index is biased low (calibration's docstring): the
            # declustered fit and its bound wherever there are hours for it, surrogate or held out
            tail = name == "omnibus" and (bool(sur_x) or long_null(seqs, windows_per_hour))
            info = calibrate_threshold(seqs, alarms_per_hour=shares[name] * false_alarms_per_hour,
                                       windows_per_hour=windows_per_hour, run=run,
                                       upper=UPPER if tail else None, declustered=tail)
            info["share"] = shares[name]
            if name == "omnibus" and sur_x:
                info["surrogate_hours"] = float(sum(len(x) for x in sur_x) * cfg.hop_s / 3600.0)
            thresholds["tests"][name] = info
        if accumulated:
            W = whitening(Jh, P, groups)
            info = calibrate_accumulated(
                make_feature=make_learning, segments=segs, nominal_w=[(f - mu) @ W for f in feats],
                held_out_w=held["w"],
                mean=mu, W=W, groups=groups, hop_s=cfg.hop_s, rate_hz=cfg.rate_hz,
                alarms_per_hour=shares["accumulated"] * false_alarms_per_hour, run=run,
                surrogate_hours=0.0, surrogate_x=sur_x,
                basis="directions" if directions is not None else "modal")
            info.update(share=shares["accumulated"], basis="directions" if directions is not None else "modal")
            thresholds["tests"]["accumulated"] = info
            thresholds["method"] += ("; the accumulated GLR and the omnibus also on surrogate nominal hours (fresh "
                                     "Gaussian realisations of the smoothed nominal spectrum, its error drawn anew; "
                                     "declustered peaks over threshold, 90 % bound over resamples of the hours)")
        elif directions is not None:
            # two-sided CUSUM per direction on the standardised projections, scaled by their held-out spread
            zs = np.vstack(held["z"])
            scale = np.maximum(zs.std(axis=0), 1e-6)
            k = CUSUM_K
            cus = [DirectionalCusum(scale=scale, k=k).update(z) for z in held["z"]]
            cinfo = calibrate_threshold(cus, alarms_per_hour=shares["cusum"] * false_alarms_per_hour,
                                        windows_per_hour=windows_per_hour, run=run)
            cinfo.update(share=shares["cusum"], kind="directional", source="glr projections",
                         scale=scale.tolist(), k=k)
        else:
            # CUSUM over T², standardised by its held-out median and 90 % quantile
            pv = np.concatenate(held["omnibus"])
            center = float(np.median(pv))
            spread = float(max(np.quantile(pv, 0.9) - center, 1e-12))
            k = 1.0
            cus = [Cusum(source=None, center=center, spread=spread, k=k).update_values(seq)
                   for seq in held["omnibus"]]
            cinfo = calibrate_threshold(cus, alarms_per_hour=shares["cusum"] * false_alarms_per_hour,
                                        windows_per_hour=windows_per_hour, run=run)
            cinfo.update(share=shares["cusum"], kind="omnibus", source="omnibus", center=center, spread=spread,
                         k=k)
        if not accumulated:
            cinfo["threshold"] = float(max(cinfo["threshold"], 3.0))
            if cfg.feature == "process":  # process anomalies come and go: the CUSUM must drain soon after one ends
                cinfo["cap"] = PROCESS_CUSUM_CAP * cinfo["threshold"]
            thresholds["tests"]["cusum"] = cinfo

        diagnostics: dict[str, Any] = {}
        if modal_note:
            diagnostics["modal"] = modal_note
        if directions is not None:
            if accumulated:  # one window's share of the accumulated test: its length-1 χ²(1) quantile
                h = float(_st.chi2.isf(np.exp(-thresholds["tests"]["accumulated"]["threshold"]), 1))
            else:
                h = thresholds["tests"]["glr"]["threshold"]
            diagnostics["detectability"] = detectability(directions, P, h)
            diagnostics["isolability"] = isolability(directions, P)
        if accumulated:
            diagnostics.update(power_diagnostics(cfg, thresholds["tests"]["accumulated"], W, directions, modal))
        if modal is not None:  # how few independent pieces of the slowest mode the nominal data hold
            memory = mode_memory(modal.frequency_hz, modal.damping_ratio,
                                 sum(s.shape[0] for s in segs) / cfg.rate_hz)
            diagnostics["calibration"] = {"slowest_mode": memory}
            warning = memory_warning(memory)
            if warning:
                diagnostics.setdefault("power", {"warnings": []}).setdefault("warnings", []).append(warning)
        from svfdi_stream import __version__

        stats = {"mean": mu.tolist(), "covariance": C.tolist(), "shrinkage": lam, "windows": int(n),
                 "effective_windows": float(n_eff), "dimension": int(d), "pooled_nominal": nominal_pooled.tolist()}
        provenance = {"sources": list(sources), "package_version": __version__,
                      "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                      "nominal_samples": int(sum(s.shape[0] for s in segs)), "command": command}
        if nv_note is not None:
            diagnostics["nominal_variation"] = nv_note
        return cls(cfg, tuple(channels), reference, stats, thresholds, directions, diagnostics, provenance,
                   variation, modal)

    # ------------------------------------------------------------------ files
    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "version": VERSION, "config": self.config.to_json(),
                "channels": list(self.channels), "reference": {k: _arr(v) for k, v in self.reference.items()},
                "stats": self.stats, "thresholds": self.thresholds,
                "directions": None if self.directions is None else self.directions.to_json(),
                "modal": None if self.modal is None else self.modal.to_json(),
                "diagnostics": self.diagnostics, "provenance": self.provenance,
                **({} if self.variation is None else {"nominal_variation": self.variation.to_json()})}

    def dumps(self) -> str:
        if self._text is None:
            self._text = json.dumps(self.to_json(), sort_keys=True, allow_nan=False)
        return self._text

    @property
    def sha256(self) -> str:
        """SHA-256 of the saved content (the bytes :meth:`save` writes)."""
        return hashlib.sha256(self.dumps().encode()).hexdigest()

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.dumps())

    @classmethod
    def load(cls, path: str | Path) -> Signature:
        file = str(path)
        try:
            text = Path(path).read_text()
        except FileNotFoundError:
            raise SignatureError("no such signature file", file=file) from None
        except (OSError, UnicodeDecodeError) as err:
            raise SignatureError(f"cannot read the signature ({err})", file=file) from None
        doc = signature_schema.parse(text, file=file)  # strict: NaN, huge integers, deep nesting named
        sig = cls.from_json(doc, file=file)
        sig._text = text if text == sig.dumps() else None
        return sig

    @classmethod
    def from_json(cls, doc: Any, *, file: str | None = None) -> Signature:
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise SignatureError(f"not an svfdi signature (no \"format\": \"{FORMAT}\")", file=file, field="format")
        v = doc.get("version")
        if not isinstance(v, int):
            raise SignatureError("signature version missing", file=file, field="version")
        if v > VERSION:
            raise SignatureError(f"signature version {v} is newer than this svfdi-stream reads ({VERSION}); "
                                 "upgrade the package", file=file, field="version")
        signature_schema.validate(doc, file=file)  # one line naming the field, before anything is built
        try:
            cfg = Config.from_json(doc["config"])
            dirs = None if doc.get("directions") is None else Directions.from_json(doc["directions"])
            modal = None if doc.get("modal") is None else ModalDirections.from_json(doc["modal"])
            sig = cls(cfg, tuple(doc["channels"]), dict(doc["reference"]), dict(doc["stats"]),
                      dict(doc["thresholds"]), dirs, dict(doc.get("diagnostics", {})),
                      dict(doc.get("provenance", {})), None, modal)
            d = len(sig.stats["mean"])
            if doc.get("nominal_variation") is not None:
                sig.variation = NominalVariation.from_json(doc["nominal_variation"], d=d)
                if not set(sig.conditions) <= set(sig.channels):
                    raise ValueError("condition channels not among the channels")
            sig.make_feature()
            if np.asarray(sig.stats["covariance"]).shape != (d, d):
                raise ValueError("covariance shape")
        except (KeyError, TypeError, ValueError) as err:
            if isinstance(err, SignatureError):
                raise
            raise SignatureError(f"damaged signature ({type(err).__name__}: {err})", file=file) from None
        return sig

    def describe(self) -> str:
        lines = [self.config.describe(), "why: " + self.config.reason.replace("; ", "\n     ")]
        t = self.thresholds["tests"]
        lines.append(f"thresholds for {self.thresholds['false_alarms_per_hour']:.3g} false alarms/h: "
                     + ", ".join(f"{k} {v['threshold']:.4g} ({v.get('tail', '')})" for k, v in t.items()))
        if self.directions is not None:
            det = self.diagnostics["detectability"]["per_parameter"]
            bad = [k for k, v in det.items() if not v["reliably_detectable"]]
            lines.append("fault directions: " + ", ".join(self.directions.parameters))
            lines.append("not reliably detectable (one window, up to 20 %): " + (", ".join(bad) or "none"))
            pairs = self.diagnostics["isolability"]["not_isolable"]
            lines.append("cannot be told apart: " + (", ".join(f"{a}~{b}" for a, b, _ in pairs) or "none"))
        if self.variation is not None:
            lines.append(self.variation.describe())
        if self.modal is not None:
            lines.append("modal directions (model-free): " + ", ".join(
                f"mode {i + 1} {f:.3g} Hz ζ {z:.2%}" for i, (f, z) in
                enumerate(zip(self.modal.frequency_hz, self.modal.damping_ratio, strict=True))))
        elif "modal" in self.diagnostics:
            lines.append(self.diagnostics["modal"])
        power = self.diagnostics.get("power", {})
        ttd = power.get("time_to_detect_s", {})
        per = ttd.get("per_parameter") or ttd.get("per_mode") or {}
        if per:
            what = f"{ttd['drift']:.0%} drift" if "drift" in ttd else f"{ttd['frequency_shift']:.0%} frequency shift"
            lines.append(f"time to detect a {what} (about): " + ", ".join(
                f"{k} {'> max' if v is None else f'{v:.0f} s'}" for k, v in per.items()))
        lines += [f"warning: {w}" for w in power.get("warnings", [])]
        return "\n".join(lines)


def _make_feature(cfg: Config, p: int, reference: dict):
    if cfg.feature == "process":
        from svfdi_stream.detect.process import ProcessFeature, ProcessReference

        return ProcessFeature(channels=p, rows=cfg.rows, cols=cfg.cols, hop=cfg.hop, decimate=cfg.decimate,
                              reference=ProcessReference.from_json(reference))
    if cfg.feature == "subspace":
        ref = SubspaceReference.from_json({k: v for k, v in reference.items() if k != "kind"})
        return SubspaceFeature(channels=p, rows=cfg.rows, cols=cfg.cols, hop=cfg.hop, decimate=cfg.decimate,
                               reference=ref)
    return SingularValueFeature(channels=p, rows=cfg.rows, cols=cfg.cols, rank=cfg.rank, hop=cfg.hop,
                                decimate=cfg.decimate, normalise=cfg.normalise,
                                mean=np.asarray(reference["mean"], float), scale=np.asarray(reference["scale"], float))
