"""Eigensystem Realization Algorithm (ERA, the paper's eqs. 7-15) and modal identification.

Symbols (the paper's): Y_k = C A^(k-1) B, k = 1, 2, ..., are the Markov parameters (p × m: p outputs,
m inputs). The block Hankel of L block rows and K block columns is

    H(s)[i*p:(i+1)*p, j*m:(j+1)*m] = Y_(i+j+1+s)          (pL × mK),  s = 0 or 1

H(0) = P D Qᵀ (the n largest singular values in D) gives the minimal realisation (eq. 15)

    C = E_pᵀ P D^(1/2),   A = D^(-1/2) Pᵀ H(1) Q D^(-1/2),   B = D^(1/2) Qᵀ E_m

whose eigenvalues z_i are the discrete poles; λ_i = ln(z_i)/dt are the continuous ones, the natural
frequency is |λ_i|/2π and the damping ratio -Re λ_i/|λ_i|; the mode shape is C ψ_i (ψ_i the eigenvector).

Data: a free decay / impulse response y(k) = C A^(k-1) B is itself a Markov sequence (m = 1). For ambient
(output-only) data the output correlations R_k = E[y(t+k) y_ref(t)ᵀ] = C A^k P C_refᵀ are (NExT): for
k >= 1 they are Markov parameters with B = A P C_refᵀ; R_0 carries the measurement-noise variance and is
left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.fft import irfft, next_fast_len, rfft

from svfdi_stream.errors import ConfigError, DataError

Kind = Literal["auto", "impulse", "ambient"]


# ----------------------------------------------------------------------------------------------- realisation

@dataclass(frozen=True)
class Realization:
    """A discrete minimal realisation from ERA.

    Attributes
    ----------
    A : (n, n), B : (n, m), C : (p, n)
        Discrete state space at the time step ``dt`` of the Markov sequence.
    sigma : (min(pL, mK),) singular values of H(0), largest first.
    order : int, n.
    rows, cols : int, the block rows L and block columns K used.
    P, Q : (pL, n), (mK, n) the dominant singular vectors (kept for the modal quality indicators).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    sigma: np.ndarray
    order: int
    rows: int
    cols: int
    P: np.ndarray = field(repr=False)
    Q: np.ndarray = field(repr=False)


def markov_hankel(markov: np.ndarray, rows: int, cols: int, shift: int = 0) -> np.ndarray:
    """H(shift): the pL × mK block Hankel of ``markov`` (N, p, m) with block (i, j) = markov[i + j + shift]."""
    N, p, m = markov.shape
    if rows + cols - 1 + shift > N:
        raise ConfigError(f"a {rows} × {cols} block Hankel H({shift}) needs {rows + cols - 1 + shift} Markov "
                          f"parameters, have {N}", field="rows")
    idx = np.arange(rows)[:, None] + np.arange(cols)[None, :] + shift  # (L, K)
    blocks = markov[idx]  # (L, K, p, m)
    return blocks.transpose(0, 2, 1, 3).reshape(rows * p, cols * m)


def order_from_gap(sigma: np.ndarray, max_order: int | None = None, rtol: float = 1e-10) -> int:
    """Model order n at the largest gap: n maximises σ_n / σ_(n+1) among the numerically non-zero σ.

    Singular values below ``rtol`` σ_1 are the numerical zero and are not considered as the order
    (a gap from σ_n to one of them is, so exact data give their exact rank).
    """
    s = np.asarray(sigma, float)
    if s.size == 0 or s[0] <= 0:
        raise DataError("the Hankel matrix is zero: no signal", field="y")
    nz = int(np.sum(s > rtol * s[0]))
    hi = min(nz, s.size - 1 if max_order is None else max_order)
    if nz <= 1 or hi < 1:
        return max(1, nz)
    ratios = s[:hi] / np.maximum(s[1:hi + 1], np.finfo(float).tiny)
    return int(np.argmax(ratios)) + 1


def realize(markov: np.ndarray, order: int | None = None, rows: int | None = None,
            cols: int | None = None) -> Realization:
    """ERA (eqs. 7-15): a minimal realisation (A, B, C) of order n from Markov parameters Y_1, Y_2, ...

    Parameters
    ----------
    markov : (N, p) or (N, p, m) array
        markov[k] = Y_(k+1) = C A^k B. A 2-D array is one input (m = 1).
    order : int, optional
        n; default from the largest singular-value gap (:func:`order_from_gap`).
    rows, cols : int, optional
        Block rows L and block columns K (L + K <= N); default L = N // 2, K = N - L.

    Examples
    --------
    >>> A = np.array([[0.9, 0.2], [-0.2, 0.9]]); B = np.array([[1.0], [0.0]]); C = np.array([[1.0, 0.5]])
    >>> Y = np.array([C @ np.linalg.matrix_power(A, k) @ B for k in range(20)])
    >>> r = realize(Y)
    >>> r.order, np.allclose(np.sort_complex(np.linalg.eigvals(r.A)), np.sort_complex(np.linalg.eigvals(A)))
    (2, True)
    """
    Y = np.asarray(markov, dtype=float)
    if Y.ndim == 2:
        Y = Y[:, :, None]
    if Y.ndim != 3:
        raise DataError(f"Markov parameters must be (N, p) or (N, p, m), got shape {Y.shape}", field="markov")
    if not np.all(np.isfinite(Y)):
        raise DataError("Markov parameters contain NaN or inf", field="markov")
    N, p, m = Y.shape
    if N < 3:
        raise DataError(f"ERA needs at least 3 Markov parameters, have {N}", field="markov")
    L = N // 2 if rows is None else int(rows)
    K = N - L if cols is None else int(cols)
    if L < 1 or K < 1 or L + K > N:
        raise ConfigError(f"rows={L}, cols={K}: need rows, cols >= 1 and rows + cols <= {N}", field="rows")
    H0 = markov_hankel(Y, L, K, 0)
    H1 = markov_hankel(Y, L, K, 1)
    Pf, s, Qt = np.linalg.svd(H0, full_matrices=False)  # eq. 7
    n = order_from_gap(s) if order is None else int(order)
    if n < 1 or n > s.size:
        raise ConfigError(f"order {n} outside 1..{s.size} (the Hankel's size)", field="order")
    if s[n - 1] <= 1e-14 * s[0]:
        raise DataError(f"order {n} exceeds the numerical rank of the Hankel matrix", field="order")
    P, Q, d = Pf[:, :n], Qt[:n].T, s[:n]
    dh, dih = np.sqrt(d), 1.0 / np.sqrt(d)
    A = (dih[:, None] * (P.T @ H1 @ Q)) * dih[None, :]  # eq. 15
    C = P[:p] * dh[None, :]
    B = dh[:, None] * Q[:m].T
    return Realization(A, B, C, s, n, L, K, P, Q)


# ----------------------------------------------------------------------------------------------- modes

@dataclass(frozen=True)
class RawModes:
    """All oscillatory modes of one realisation (one per conjugate pair), sorted by frequency."""

    eigenvalues: np.ndarray  # continuous λ
    frequency_hz: np.ndarray
    damping_ratio: np.ndarray
    shapes: np.ndarray  # (n_modes, p) complex, largest component 1
    mac: np.ndarray  # Juang-Pappa modal amplitude coherence (input side)
    mac_out: np.ndarray  # the same on the output (observability) side
    mpc: np.ndarray  # modal phase collinearity of the shape
    contribution: np.ndarray  # ||P D^(1/2) ψ_i|| · ||row i of ψ⁻¹ D^(1/2) Qᵀ||: the mode's share of H(0)


def _normalise_shape(phi: np.ndarray) -> np.ndarray:
    k = int(np.argmax(np.abs(phi)))
    return phi / phi[k] if abs(phi[k]) > 0 else phi


def _mpc(phi: np.ndarray) -> float:
    """Modal phase collinearity: 1 for a real (mono-phase) shape, 0 for a circular one."""
    X = np.stack([phi.real, phi.imag])
    S = X @ X.T
    mu = np.linalg.eigvalsh(S)
    tot = mu.sum()
    return float(((mu[1] - mu[0]) / tot) ** 2) if tot > 0 else 0.0


def _coherence(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    return float(abs(np.vdot(a, b)) / (na * nb)) if na > 0 and nb > 0 else 0.0


def modal_parameters(r: Realization, dt: float, scale: np.ndarray | None = None) -> RawModes:
    """Modal parameters of a realisation at time step ``dt``; ``scale`` multiplies the output rows of C.

    Only oscillatory modes are returned (one per complex-conjugate pair of discrete eigenvalues; real
    eigenvalues are not vibration modes). Quality: ``mac`` is Juang and Pappa's modal amplitude coherence:
    the coherence between the identified modal amplitude history b_i [1, z_i, ..., z_i^(K-1)] and the row
    i of ψ⁻¹ D^(1/2) Qᵀ (what the data say); ``mac_out`` is the same test on the observability side,
    φ_i [1, z_i, ..., z_i^(L-1)] against column i of P D^(1/2) ψ (the two together are the extended MAC);
    ``mpc`` is the modal phase collinearity of the shape. Noise modes score low on ``mac``.
    """
    z, psi = np.linalg.eig(r.A)  # A ψ = ψ diag(z)
    psi_inv = np.linalg.inv(psi)
    dh = np.sqrt(r.sigma[: r.order])
    Qm = psi_inv @ (dh[:, None] * r.Q.T)  # (n, mK) modal amplitude histories from the data
    Pm = (r.P * dh[None, :]) @ psi  # (pL, n) modal observability from the data
    p, m = r.C.shape[0], r.B.shape[1]
    sel = np.flatnonzero(z.imag > 0)
    lam = np.log(z[sel]) / dt
    sel = sel[np.argsort(np.abs(lam))]
    lam = np.log(z[sel]) / dt
    wn = np.abs(lam)
    shapes, mac, mac_out, mpc, contribution = [], [], [], [], []
    for j in sel:
        zj = z[j]
        contribution.append(float(np.linalg.norm(Pm[:, j]) * np.linalg.norm(Qm[j])))
        mac.append(_coherence(np.kron(zj ** np.arange(r.cols), Qm[j, :m]), Qm[j]))
        mac_out.append(_coherence(np.kron(zj ** np.arange(r.rows), Pm[:p, j]), Pm[:, j]))
        phi = r.C @ psi[:, j]
        if scale is not None:
            phi = phi * scale
        phi = _normalise_shape(phi)
        shapes.append(phi)
        mpc.append(_mpc(phi))
    return RawModes(lam, wn / (2 * np.pi), -lam.real / np.maximum(wn, np.finfo(float).tiny),
                    np.array(shapes, complex).reshape(len(sel), p), np.array(mac), np.array(mac_out),
                    np.array(mpc), np.array(contribution))


# ----------------------------------------------------------------------------------------------- NExT

def correlation_sums(y: np.ndarray, max_lag: int, refs: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Σ_t y[t+k] y[t, refs]ᵀ for k = 0..max_lag (FFT, zero-padded: no wrap-around) and the pair counts N-k.

    Returns ``(S, counts)`` with S of shape (max_lag + 1, p, len(refs)); S / counts[:, None, None] is the
    unbiased correlation estimate R_k.
    """
    N, p = y.shape
    nfft = next_fast_len(N + max_lag + 1)
    Yf = rfft(y, n=nfft, axis=0)
    S = np.empty((max_lag + 1, p, len(refs)))
    for c, j in enumerate(refs):
        S[:, :, c] = irfft(Yf * np.conj(Yf[:, j])[:, None], n=nfft, axis=0)[: max_lag + 1]
    return S, (N - np.arange(max_lag + 1)).astype(float)


def correlations(y: np.ndarray, max_lag: int, refs: Sequence[int] | None = None) -> np.ndarray:
    """Unbiased output correlations R_k = 1/(N-k) Σ_t y[t+k] y_ref[t]ᵀ, k = 0..max_lag: (max_lag+1, p, m).

    >>> rng = np.random.default_rng(0); y = rng.standard_normal((20000, 2))
    >>> R = correlations(y, 3); R.shape, bool(abs(R[0, 0, 0] - 1) < 0.05), bool(abs(R[2, 0, 0]) < 0.05)
    ((4, 2, 2), True, True)
    """
    y = np.asarray(y, float)
    refs = list(range(y.shape[1])) if refs is None else list(refs)
    S, counts = correlation_sums(y, max_lag, refs)
    return S / counts[:, None, None]


# ----------------------------------------------------------------------------------------------- identify

@dataclass(frozen=True)
class ModalResult:
    """Identified modes, sorted by frequency.

    Attributes
    ----------
    frequency_hz, damping_ratio : (n_modes,) undamped natural frequency and damping ratio.
    std_frequency_hz, std_damping_ratio : (n_modes,) their statistical uncertainty (see ``uncertainty``).
    shapes : (n_modes, p) complex mode shapes at the outputs, largest component 1.
    mac, mac_out, mpc : (n_modes,) quality indicators (see :func:`modal_parameters`).
    eigenvalues : (n_modes,) continuous poles λ (upper half plane).
    kind : "impulse" or "ambient", what the data were taken to be.
    order : model order n; rows, cols: block rows L, block columns K; decimation: lag stride q.
    dt : sample period of the data; sigma: singular values of H(0).
    uncertainty : how the std were estimated.
    channels : output names, if given.
    """

    frequency_hz: np.ndarray
    damping_ratio: np.ndarray
    std_frequency_hz: np.ndarray
    std_damping_ratio: np.ndarray
    shapes: np.ndarray
    mac: np.ndarray
    mac_out: np.ndarray
    mpc: np.ndarray
    eigenvalues: np.ndarray
    kind: str
    order: int
    rows: int
    cols: int
    decimation: int
    dt: float
    sigma: np.ndarray
    uncertainty: str
    channels: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.frequency_hz.size)

    def to_json(self) -> dict:
        """``{"modes": [{"frequency_hz", "damping_ratio", "shape", "mac", ...}], ...}``, sorted by frequency.

        ``shape`` is the real part of the normalised complex shape (its phase is in ``shape_phase_deg``).
        """
        modes = []
        for i in range(len(self)):
            phi = self.shapes[i]
            modes.append({
                "frequency_hz": float(self.frequency_hz[i]),
                "damping_ratio": float(self.damping_ratio[i]),
                "std_frequency_hz": _num(self.std_frequency_hz[i]),
                "std_damping_ratio": _num(self.std_damping_ratio[i]),
                "shape": [float(v) for v in phi.real],
                "shape_phase_deg": [float(v) for v in np.degrees(np.angle(phi))],
                "mac": float(self.mac[i]),
                "mac_out": float(self.mac_out[i]),
                "mpc": float(self.mpc[i]),
            })
        return {"modes": modes, "channels": list(self.channels), "kind": self.kind, "order": self.order,
                "rows": self.rows, "cols": self.cols, "decimation": self.decimation,
                "sample_period_s": self.dt, "uncertainty": self.uncertainty}


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def _validate(y: np.ndarray, dt: float) -> np.ndarray:
    try:
        arr = np.asarray(y, dtype=float)
    except (TypeError, ValueError):
        raise DataError("samples are not numeric", field="y") from None
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] < 1:
        raise DataError(f"samples must be (N, p), got shape {arr.shape}", field="y")
    if not np.all(np.isfinite(arr)):
        bad = int(np.sum(~np.isfinite(arr)))
        raise DataError(f"{bad} samples are NaN or inf; identification needs finite data", field="y")
    if not (np.isfinite(dt) and dt > 0):
        raise ConfigError(f"sample period must be positive, got {dt}", field="dt")
    if arr.shape[0] < 32:
        raise DataError(f"too little data: {arr.shape[0]} samples, ERA needs at least 32", field="y")
    return arr


def detect_kind(y: np.ndarray) -> str:
    """'impulse' for a record that starts at rest and decays, else 'ambient'.

    A record is taken as an impulse response (free decay) when, on every channel, the first sample is below
    5 % of the channel's peak (it starts at rest: the impulse acts after it), the peak lies in the first
    fifth of the record and the rms of the first fifth exceeds that of the last fifth. A stationary ambient
    record fails these together with a negligible probability.
    """
    N = y.shape[0]
    yc = y
    peak = np.max(np.abs(yc), axis=0)
    fifth = max(1, N // 5)
    at_rest = np.all(np.abs(yc[0]) <= 0.05 * peak)
    early_peak = np.all(np.argmax(np.abs(yc), axis=0) < fifth)
    decays = np.all(np.sqrt(np.mean(yc[:fifth] ** 2, 0)) > np.sqrt(np.mean(yc[-fifth:] ** 2, 0)))
    return "impulse" if (at_rest and early_peak and decays) else "ambient"


def _spectrum(y: np.ndarray, dt: float) -> tuple[float, float, int]:
    """(f_lo, f_hi, n_peaks) from the channels' summed normalised Welch spectrum.

    Peaks are local maxima rising 10 dB above their surroundings (prominence 1 in log10); f_lo is the
    lowest, n_peaks their number (a guess at the number of modes); f_hi is the highest frequency where the
    spectrum exceeds 100 times its noise floor (the median over the top half of the band).
    """
    from scipy.signal import find_peaks, welch

    f, pxx = welch(y, fs=1.0 / dt, nperseg=min(y.shape[0], 4096), axis=0, detrend="constant")
    s = np.sum(pxx / np.maximum(np.sum(pxx, axis=0), np.finfo(float).tiny), axis=1)
    top = s[f >= 0.25 / dt]
    floor = float(np.median(top)) if top.size else 0.0
    sig = np.flatnonzero(s > max(100.0 * floor, 1e-8 * float(s.max())))
    f_hi = float(f[sig[-1]]) if sig.size else 0.5 / dt
    peaks, _ = find_peaks(np.log10(np.maximum(s, 1e-300)), prominence=1.0)
    peaks = peaks[f[peaks] > 0]
    f_lo = float(f[peaks[0]]) if peaks.size else max(float(f[1]), f_hi / 10.0)
    return f_lo, max(f_hi, f_lo), int(max(1, peaks.size))


def _physical(raw: RawModes, nyquist: float, min_mac: float, max_damping: float) -> np.ndarray:
    return ((raw.damping_ratio > 0) & (raw.damping_ratio < max_damping) & (raw.mac >= min_mac)
            & (raw.frequency_hz < 0.95 * nyquist))


def _match(ref_f: np.ndarray, ref_shapes: np.ndarray, raw: RawModes, tol: float = 0.05) -> np.ndarray:
    """Index into ``raw`` of the mode matching each reference mode (frequency and shape), -1 if none."""
    out = np.full(ref_f.size, -1)
    if raw.frequency_hz.size == 0:
        return out
    for i, (f, phi) in enumerate(zip(ref_f, ref_shapes, strict=True)):
        df = np.abs(raw.frequency_hz - f) / f
        mac = np.array([_coherence(phi, s) ** 2 for s in raw.shapes])
        score = df + 0.1 * (1 - mac)
        j = int(np.argmin(score))
        if df[j] < tol:
            out[i] = j
    return out


def identify(
    y: np.ndarray,
    dt: float,
    order: int | None = None,
    *,
    kind: Kind = "auto",
    rows: int | None = None,
    cols: int | None = None,
    decimate: int | None = None,
    refs: Sequence[int] | None = None,
    segments: int = 8,
    min_mac: float = 0.95,
    max_damping: float = 0.2,
    max_std_frequency: float = 0.01,
    channels: Sequence[str] = (),
) -> ModalResult:
    """Identify modes from output data: ERA on the impulse response, or on NExT correlations (ambient).

    Parameters
    ----------
    y : (N, p) array
        Output samples (a 1-D array is one channel). NaN or inf, or too few samples, raise DataError.
    dt : float
        Sample period in seconds.
    order : int, optional
        ERA model order n (twice the number of modes sought). Default for an impulse response: the largest
        singular-value gap (:func:`order_from_gap`; exact data give their rank). Default for ambient data:
        4 × the number of spectral peaks (at least 8) — overspecified on purpose, since correlation noise
        biases a just-sized model; the noise modes this adds are dropped by the quality filter below.
    kind : "auto", "impulse" or "ambient"
        "impulse": y is a free decay / impulse response whose sample 0 is the instant of the impulse
        (y[0] is the feedthrough, y[1:] the Markov parameters). "ambient": stationary output-only data;
        the unbiased output correlations R_1, R_2, ... against the reference channels are the Markov
        parameters (NExT). "auto": :func:`detect_kind`.
    rows, cols : int, optional
        Block rows L and block columns K of H(0), in (decimated) lags. Default: the rows span 2.5 periods
        of the lowest spectral peak (at most 400 Hankel rows), K = L for ambient data, K up to the rest of
        the record for an impulse response.
    decimate : int, optional
        Lag stride q: the Markov sequence is taken every q samples. A free decay and a correlation function
        are both free responses, so sampling them every q steps is exact (the Markov sequence of A^q), no
        anti-alias filter needed, provided the modes lie below 1/(2 q dt). Default: from the spectrum, so
        that the highest frequency with significant power sits below a quarter of the new sampling rate.
    refs : sequence of int, optional
        Reference channels for NExT (default: all channels, up to 8 of them).
    segments : int
        Ambient data: the record is split into this many segments for the uncertainty (below).
    min_mac, max_damping : float
        Modes with a modal amplitude coherence below ``min_mac``, a damping ratio outside (0, max_damping) or
        a frequency near the Nyquist frequency are dropped as noise / computational modes. Ambient data:
        a mode must also be found again in at least 3/4 of the jackknife pools with a jackknife frequency
        std below ``max_std_frequency`` (relative), and of two such modes within 2 % in frequency with
        alike shapes (a split pole) the one with the larger contribution to H(0) is kept.
    channels : sequence of str
        Output names for the JSON.

    Returns
    -------
    ModalResult
        ``std_frequency_hz`` / ``std_damping_ratio``: for ambient data, the delete-one-segment jackknife
        standard error — the correlation sums of the ``segments`` segments are pooled leaving one out, each
        pool identified at the same order, the modes matched by frequency and shape, and
        var = (g-1)/g Σ (θ_(-s) - θ̄)². For an impulse response (no repeated segments) it is the spread
        (sample std) over a small stabilisation set — the rows at L, 3L/4 and L/2 and the orders n, n+2,
        n+4 where the data's rank allows — a numerical-consistency measure rather than a noise error.
        Calibration (chain4, 20 min at 100 Hz and 40 dB, 30 seeds): the jackknife damping std was within
        ~20 % of the seed-to-seed spread, 1.7 % of damping errors exceeded 3σ (small damping estimates
        come with small std, so the tail is heavier than normal) and frequencies were within 0.35 %.
        A jackknife std from g segments has g - 1 degrees of freedom, so error / std is roughly Student's t
        with g - 1 = 7 degrees of freedom, not normal: about 2 % beyond 3 std and 0.5 % beyond 4 std are
        expected. Measured over 40 further seeds: chain4 3.1 % beyond 3 std (largest 4.6), frequencies
        within 0.35 %; two modes 4x apart (0.25 and 1 Hz, both ζ = 0.2 %) 2.5 % beyond 3 std (largest
        4.2), frequencies within 0.62 % (0.25 Hz mode; within 0.25 % in 39 of 40 seeds).

    Examples
    --------
    >>> from svfdi_stream.models.plants import get_plant
    >>> from svfdi_stream.models.simulate import simulate
    >>> sim = simulate(get_plant("paper-coupled"), duration_s=60, rate_hz=20, excitation="impulse", snr_db=None)
    >>> modes = identify(sim.y, 0.05)
    >>> np.round(modes.frequency_hz * 2 * np.pi, 4)
    array([0.8715, 2.0974, 4.903 ])
    """
    y = _validate(y, dt)
    N, p = y.shape
    if kind not in ("auto", "impulse", "ambient"):
        raise ConfigError(f"unknown kind {kind!r}: use auto, impulse or ambient", field="kind")
    if segments < 1:
        raise ConfigError("segments must be a positive integer", field="segments")
    chosen = detect_kind(y) if kind == "auto" else kind
    if chosen == "ambient":
        y = y - y.mean(axis=0)
    scale = np.sqrt(np.mean(y**2, axis=0))
    if np.any(scale <= 0):
        raise DataError(f"channel {int(np.argmin(scale))} is constant: nothing to identify", field="y")
    yn = y / scale

    f_lo, f_hi, n_peaks = _spectrum(yn, dt)
    if decimate is None:
        q = max(1, int(np.floor(1.0 / (dt * 4.0 * f_hi))))
    else:
        q = int(decimate)
        if q < 1:
            raise ConfigError(f"decimation must be >= 1, got {decimate}", field="decimate")
    dq = q * dt
    if rows is None:
        span = 2.5 if chosen == "impulse" else 1.25  # periods of the lowest spectral peak
        L = int(np.ceil(span / (f_lo * dq)))
        L = int(np.clip(L, int(np.ceil(max(24, 6 * n_peaks) / p)), max(1, 400 // p)))
    else:
        L = int(rows)

    if chosen == "impulse":
        markov = yn[1::q]
        Nm = markov.shape[0]
        if Nm < 8:
            raise DataError(f"too little data: an impulse response of {N} samples at stride {q} gives {Nm} "
                            "Markov parameters", field="y")
        L = min(L, Nm // 3) if rows is None else L
        K = (min(Nm - L, max(2 * L, 2000)) if cols is None else int(cols))
        if L + K > Nm:
            raise DataError(f"too little data for rows={L}, cols={K}: {Nm} Markov parameters", field="y")
        r = realize(markov, order, L, K)
        n = r.order
        raw = modal_parameters(r, dq, scale)
        sel = _physical(raw, 0.5 / dq, min_mac, max_damping)
        variants = []
        for Lv in sorted({L, max(1, (3 * L) // 4), max(1, L // 2)}):
            for nv in (n, n + 2, n + 4):
                if nv > min(p * Lv, K):
                    continue
                try:
                    rv = realize(markov, nv, Lv, K)
                except (DataError, ConfigError):
                    continue
                variants.append(modal_parameters(rv, dq, scale))
        how = "spread over a stabilisation set (rows L, 3L/4, L/2; orders n, n+2, n+4 where the rank allows)"
    else:
        refs = list(range(min(p, 8))) if refs is None else [int(c) for c in refs]
        if not refs or min(refs) < 0 or max(refs) >= p:
            raise ConfigError(f"reference channels {refs} outside 0..{p - 1}", field="refs")
        K = L if cols is None else int(cols)
        max_lag = q * (L + K)
        if N < 10 * max_lag:
            raise DataError(f"too little data: {N} samples for correlations up to lag {max_lag} "
                            f"({max_lag * dt:g} s); need at least {10 * max_lag}", field="y")
        g = int(max(1, min(segments, N // (5 * max_lag))))
        edges = np.linspace(0, N, g + 1).astype(int)
        sums, counts = [], []
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            S, c = correlation_sums(yn[a:b], max_lag, refs)
            sums.append(S[::q][1:])
            counts.append(c[::q][1:])
        S_tot, c_tot = sum(sums), sum(counts)
        markov = S_tot / c_tot[:, None, None]
        if order is None:  # overspecified on purpose: the noise modes it adds are dropped below
            order = int(min(max(8, 4 * n_peaks), p * L - 1, len(refs) * K - 1))
        r = realize(markov, order, L, K)
        n = r.order
        raw = modal_parameters(r, dq, scale)
        sel = _physical(raw, 0.5 / dq, min_mac, max_damping)
        variants = []
        if g >= 3:
            for s in range(g):
                Ms = (S_tot - sums[s]) / (c_tot - counts[s])[:, None, None]
                try:
                    variants.append(modal_parameters(realize(Ms, n, L, K), dq, scale))
                except (DataError, ConfigError):
                    continue
        how = f"delete-one-segment jackknife over {g} segments of {(edges[1] - edges[0]) * dt:g} s"

    idx = np.flatnonzero(sel)
    f = raw.frequency_hz[idx]
    std_f, std_z = np.full(idx.size, np.nan), np.full(idx.size, np.nan)
    found = np.zeros(idx.size, int)
    if variants:
        F = np.full((len(variants), idx.size), np.nan)
        Z = np.full_like(F, np.nan)
        for v, rv in enumerate(variants):
            j = _match(f, raw.shapes[idx], rv)
            ok = j >= 0
            F[v, ok], Z[v, ok] = rv.frequency_hz[j[ok]], rv.damping_ratio[j[ok]]
        found = np.sum(~np.isnan(F), axis=0)
        for i in range(idx.size):
            fi, zi = F[~np.isnan(F[:, i]), i], Z[~np.isnan(Z[:, i]), i]
            if fi.size >= 3:
                if chosen == "ambient":  # jackknife
                    gg = fi.size
                    std_f[i] = np.sqrt((gg - 1) / gg * np.sum((fi - fi.mean()) ** 2))
                    std_z[i] = np.sqrt((gg - 1) / gg * np.sum((zi - zi.mean()) ** 2))
                else:
                    std_f[i], std_z[i] = fi.std(ddof=1), zi.std(ddof=1)
    if chosen == "ambient" and variants:
        # A physical mode is found again in (nearly) every jackknife pool at a steady frequency;
        # a noise mode of the correlation estimates wanders or disappears.
        steady = (found >= 0.75 * len(variants)) & (std_f < max_std_frequency * f)
        keep = _drop_twins(np.flatnonzero(steady), raw, idx)
    else:
        keep = np.arange(idx.size)
    idx, std_f, std_z = idx[keep], std_f[keep], std_z[keep]
    return ModalResult(raw.frequency_hz[idx], raw.damping_ratio[idx], std_f, std_z, raw.shapes[idx],
                       raw.mac[idx], raw.mac_out[idx], raw.mpc[idx], raw.eigenvalues[idx], chosen, n, r.rows,
                       r.cols, q, float(dt), r.sigma, how, tuple(channels))


def _drop_twins(keep: np.ndarray, raw: RawModes, idx: np.ndarray, tol: float = 0.02) -> np.ndarray:
    """Of two kept modes that overlap in frequency with alike shapes, keep the larger contribution.

    Overspecified ERA on noisy correlations sometimes splits one physical mode into two close poles, or
    adds a heavily damped pole beside a lightly damped one. Two modes overlap when their frequencies are
    closer than ``tol`` or than the larger damping ratio (the half-power half-width ζ f of the broader
    peak), both relative to the frequency.
    """
    out: list[int] = []
    f, z = raw.frequency_hz, raw.damping_ratio
    for k in sorted(keep, key=lambda k: -raw.contribution[idx[k]]):
        i = idx[k]
        if all(abs(f[i] - f[idx[o]]) > max(tol, z[i], z[idx[o]]) * f[i]
               or _coherence(raw.shapes[i], raw.shapes[idx[o]]) ** 2 < 0.8 for o in out):
            out.append(k)
    return np.array(sorted(out, key=lambda k: raw.frequency_hz[idx[k]]), int)
