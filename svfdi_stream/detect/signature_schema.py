"""The signature file's schema: what a signature must hold before a monitor is built from it.

A signature comes from disk and may be damaged, hand-edited or hostile. :func:`parse` reads its JSON
strictly and :func:`validate` checks the document; both raise :class:`~svfdi_stream.errors.SignatureError`
with one line naming the file and the field (``stats.covariance[3][7]``), never a traceback:

- the JSON itself: ``NaN`` / ``Infinity`` tokens, numbers that overflow to infinity, integers of more
  than 18 digits and nesting deeper than :data:`MAX_DEPTH` are refused wherever they appear;
- the structure (:data:`SCHEMA`): required keys, types, array shapes against the signature's own
  dimensions (p channels, d feature dimension, q fault directions, L block rows, r rank), positive
  values where a zero or a negative one cannot work (thresholds, scales, spreads, rates, sizes), a
  positive-definite covariance Σ (a Cholesky factorisation succeeds) and a Hankel matrix of bounded size.

Keys the schema does not name are allowed (a newer learner may add fields); a new field gets its check by
adding one entry to :data:`SCHEMA` (a nested dict of :class:`Rule` objects). Positivity rules keyed by
*name* (:data:`POSITIVE_KEYS`) apply to every test in ``thresholds.tests``, whatever tests a signature has.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from svfdi_stream.errors import SignatureError

#: Deepest nesting of a signature document (the learner writes 5 levels).
MAX_DEPTH = 32
#: Largest integer literal, in digits (sizes and counts; a 4000-digit "rows" must not reach an allocation).
MAX_INT_DIGITS = 18
#: Largest configuration size (rows, cols, rank, hop, decimate) and Hankel matrix (pL × K entries).
MAX_SIZE = 10_000_000
MAX_HANKEL_ENTRIES = 1 << 26
#: Keys whose values must be positive wherever they appear in a threshold test.
POSITIVE_KEYS = ("threshold", "scale", "spread")


class _Token:
    """A JSON token a signature may not hold (NaN, Infinity, a huge integer), kept to be reported with
    its field by :func:`validate`."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text if len(self.text) < 24 else f"an integer of {len(self.text.lstrip('-'))} digits"


def _int(text: str) -> int | _Token:
    return _Token(text) if len(text.lstrip("-")) > MAX_INT_DIGITS else int(text)


def parse(text: str, *, file: str | None = None) -> Any:
    """The JSON document of a signature; bad tokens are kept as markers for :func:`validate` to name."""
    try:
        return json.loads(text, parse_constant=_Token, parse_int=_int)
    except RecursionError:
        raise SignatureError(f"not a signature (JSON nested deeper than {MAX_DEPTH} levels)", file=file) from None
    except json.JSONDecodeError as err:
        raise SignatureError(f"not a signature (invalid JSON: {err.msg} at line {err.lineno})", file=file) from None
    except ValueError as err:  # e.g. a float literal Python refuses
        raise SignatureError(f"not a signature (invalid JSON: {err})", file=file) from None


def _join(path: str, key: Any) -> str:
    return f"{path}[{key}]" if isinstance(key, int) else (f"{path}.{key}" if path else str(key))


def _scan(doc: Any, file: str | None) -> None:
    """Refuse bad tokens, non-finite numbers and deep nesting anywhere in the document (iteratively)."""
    stack: list[tuple[Any, str, int]] = [(doc, "", 0)]
    while stack:
        node, path, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise SignatureError(f"nested deeper than {MAX_DEPTH} levels", file=file, field=path)
        if isinstance(node, _Token):
            raise SignatureError(f"{node!r} is not a value a signature may hold", file=file, field=path)
        if isinstance(node, float) and not math.isfinite(node):
            raise SignatureError(f"{node} is not a finite number", file=file, field=path)
        if isinstance(node, dict):
            stack += [(v, _join(path, k), depth + 1) for k, v in node.items()]
        elif isinstance(node, list):
            # arrays of plain numbers are the bulk of a signature: one pass without a stack entry each
            if node and all(type(v) is float or type(v) is int for v in node):
                bad = [i for i, v in enumerate(node) if type(v) is float and not math.isfinite(v)]
                if bad:
                    raise SignatureError(f"{node[bad[0]]} is not a finite number", file=file,
                                         field=_join(path, bad[0]))
                continue
            stack += [(v, _join(path, i), depth + 1) for i, v in enumerate(node)]


# ------------------------------------------------------------------------------------------- rules


@dataclass
class Context:
    """The signature's dimensions, bound as the rules meet them (``p``, ``d``, ``q``, ``pL``, ``r``)."""

    file: str | None
    dims: dict[str, int] = field(default_factory=dict)

    def fail(self, path: str, message: str) -> SignatureError:
        return SignatureError(message, file=self.file, field=path)


@dataclass
class Rule:
    """One value's check: ``check(value, path, ctx)`` raises through ``ctx.fail``; ``optional`` keys may be
    missing (or null)."""

    check: Callable[[Any, str, Context], None]
    optional: bool = False


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def integer(lo: int = 1, hi: int = MAX_SIZE, *, optional: bool = False, bind: str | None = None) -> Rule:
    def check(v, path, ctx):
        if isinstance(v, bool) or not isinstance(v, int):
            raise ctx.fail(path, f"must be an integer, not {type(v).__name__}")
        if not lo <= v <= hi:
            raise ctx.fail(path, f"must be between {lo} and {hi}, not {v}")
        if bind:
            ctx.dims[bind] = v
    return Rule(check, optional)


def number(*, positive: bool = False, lo: float | None = None, hi: float | None = None,
           optional: bool = False) -> Rule:
    def check(v, path, ctx):
        if not _number(v):
            raise ctx.fail(path, f"must be a number, not {type(v).__name__}")
        if positive and not v > 0:
            raise ctx.fail(path, f"must be positive, not {v}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise ctx.fail(path, f"must be between {lo} and {hi}, not {v}")
    return Rule(check, optional)


def text(*choices: str, optional: bool = False) -> Rule:
    def check(v, path, ctx):
        if not isinstance(v, str):
            raise ctx.fail(path, f"must be a string, not {type(v).__name__}")
        if choices and v not in choices:
            raise ctx.fail(path, f"must be one of {', '.join(choices)}, not {v!r}")
    return Rule(check, optional)


def names(*, bind: str | None = None, optional: bool = False, length: str | None = None) -> Rule:
    """A non-empty list of unique non-empty strings (channels, parameters)."""
    def check(v, path, ctx):
        if not isinstance(v, list) or not v or not all(isinstance(s, str) and s for s in v):
            raise ctx.fail(path, "must be a non-empty list of names")
        if len(set(v)) != len(v):
            raise ctx.fail(path, "has a name twice")
        if length is not None and length in ctx.dims and len(v) != ctx.dims[length]:
            raise ctx.fail(path, f"has {len(v)} names, expected {ctx.dims[length]} ({length})")
        if bind:
            ctx.dims[bind] = len(v)
    return Rule(check, optional)


def array(*shape: str | int | None, positive: bool = False, optional: bool = False,
          spd: bool = False) -> Rule:
    """A numeric array of ``shape``: an int is a fixed size, a name a dimension (bound on first sight), None
    any size. ``spd``: symmetric positive definite."""
    def check(v, path, ctx):
        if not isinstance(v, list):
            raise ctx.fail(path, f"must be an array, not {type(v).__name__}")
        try:
            a = np.asarray(v, dtype=np.float64)
        except (ValueError, TypeError):
            raise ctx.fail(path, "must be a numeric array of equal-length rows") from None
        if a.ndim != len(shape):
            raise ctx.fail(path, f"must have {len(shape)} dimension(s), not {a.ndim} (shape {a.shape})")
        for n, want in zip(a.shape, shape, strict=True):
            if isinstance(want, str):
                want = ctx.dims.setdefault(want, n)
            if want is not None and n != want:
                raise ctx.fail(path, f"has shape {a.shape}, expected ({', '.join(map(str, _shown(shape, ctx)))})")
        if positive and not (a > 0).all():
            raise ctx.fail(path, "must be positive everywhere")
        if spd:
            if a.size == 0 or not np.allclose(a, a.T, rtol=1e-9, atol=1e-12 * float(np.abs(a).max() or 1)):
                raise ctx.fail(path, "must be a symmetric matrix")
            try:
                np.linalg.cholesky(a)
            except np.linalg.LinAlgError:
                raise ctx.fail(path, "must be positive definite (it is singular or indefinite)") from None
    return Rule(check, optional)


def kinds(*, optional: bool = False) -> Rule:
    """The kinds of a mode's modal directions: frequency, damping, then zero or more shape."""
    def check(v, path, ctx):
        if not isinstance(v, list) or v[:2] != ["frequency", "damping"] or any(k != "shape" for k in v[2:]):
            raise ctx.fail(path, "must be [frequency, damping] followed by zero or more shape")
    return Rule(check, optional)


def boolean(*, optional: bool = False) -> Rule:
    def check(v, path, ctx):
        if not isinstance(v, bool):
            raise ctx.fail(path, f"must be true or false, not {type(v).__name__}")
    return Rule(check, optional)


def _shown(shape, ctx) -> list:
    return [ctx.dims.get(s, s) if isinstance(s, str) else ("any" if s is None else s) for s in shape]


def obj(spec: dict[str, Any], *, optional: bool = False, each: Any = None) -> Rule:
    """A JSON object: ``spec`` names the keys it must (or may) have; others are allowed. ``each`` is a spec
    every value must meet (for objects keyed by name, like the threshold tests)."""
    def check(v, path, ctx):
        if not isinstance(v, dict):
            raise ctx.fail(path, f"must be an object, not {type(v).__name__}")
        _apply(spec, v, path, ctx)
        if each is not None:
            for k, item in v.items():
                _apply_rule(each, item, _join(path, k), ctx)
    return Rule(check, optional)


def _apply_rule(rule: Any, v: Any, path: str, ctx: Context) -> None:
    rule = obj(rule) if isinstance(rule, dict) else rule
    rule.check(v, path, ctx)


def _apply(spec: dict[str, Any], doc: dict, path: str, ctx: Context) -> None:
    for key, rule in spec.items():
        where = _join(path, key)
        optional = isinstance(rule, Rule) and rule.optional
        if doc.get(key) is None:
            if optional:
                continue
            raise ctx.fail(where, "is missing")
        _apply_rule(rule, doc[key], where, ctx)


def _positive_by_name(v, path, ctx):
    """Every test: the values named in :data:`POSITIVE_KEYS` positive (a number or an array)."""
    for key in POSITIVE_KEYS:
        if key in v and v[key] is not None:
            x = v[key]
            rule = array(None, positive=True) if isinstance(x, list) else number(positive=True)
            rule.check(x, _join(path, key), ctx)


def _test(required: dict[str, Any]) -> Rule:
    def check(v, path, ctx):
        obj(required).check(v, path, ctx)
        _positive_by_name(v, path, ctx)
    return Rule(check)


#: The signature document, as :meth:`Signature.to_json` writes it (versions 1 and 2).
SCHEMA: dict[str, Any] = {
    "format": text("svfdi-signature"),
    "version": integer(1, 1_000_000),
    "channels": names(bind="p"),
    "config": {
        "feature": text("sv", "subspace", "process"),
        "rate_hz": number(positive=True),
        "decimate": integer(bind="decimate"),
        "rows": integer(bind="L"),
        "cols": integer(bind="K"),
        "rank": integer(bind="r"),
        "hop": integer(),
        "normalise": text(optional=True),
    },
    "reference": obj({"kind": text("sv", "subspace", "process", optional=True)}),
    "stats": {
        "mean": array("d"),
        "covariance": array("d", "d", spd=True),
        "pooled_nominal": array(None, optional=True),
        "windows": integer(0, 10**15, optional=True),
    },
    "thresholds": {
        "false_alarms_per_hour": number(positive=True),
        "windows_per_hour": number(positive=True, optional=True),
        "tests": obj({"omnibus": _test({"threshold": number(positive=True)})}, each=_test({})),
    },
    "directions": obj({"parameters": names(bind="q"), "J": array("d", "q"), "Jp": array(None, "q"),
                       "step": array("q")}, optional=True),
    # version 2: modal directions, per identified mode one column per kind (frequency, damping, then any
    # shape directions; files without "kinds" have the first two only)
    "modal": obj({"frequency_hz": array("modes", positive=True), "damping_ratio": array("modes"),
                  "J": array("d", None), "Jp": array(None, None), "kinds": kinds(optional=True)}, optional=True),
}

#: The version-1 CUSUM test (absent when the signature has the accumulated GLR).
CUSUM = _test({"threshold": number(positive=True), "k": number(lo=0.0),
               "cap": number(positive=True, optional=True)})
#: The accumulated GLR's parameters (version 2, ``thresholds.tests.accumulated.test``).
ACCUMULATED = {"basis": text("directions", "modal"), "threshold": number(positive=True),
               "test": {"lengths": array("M", positive=True), "lrv": array("M", "c", positive=True),
                        "bias_var": array("c"), "clip": array("c", positive=True, optional=True)}}

#: The reference of each feature (checked after the configuration has bound p, L and r).
REFERENCES: dict[str, dict[str, Any]] = {
    "sv": {"mean": array("p"), "scale": array("p", positive=True)},
    "subspace": {"mean": array("p"), "scale": array("p", positive=True), "U0": array("pL", "r"),
                 "V0": array("pL", "r"), "U0perp": array("pL", None), "Wf": array("pL", "pL"),
                 "Wp": array("pL", "pL"), "ridge": number(lo=0.0, optional=True)},
    # the PCA model of the stacked samples (detect/process.py): r components and their eigenvalues
    "process": {"mean": array("p"), "scale": array("p", positive=True), "components": array("pL", "r"),
                "eigenvalues": array("r", positive=True), "t2_mean": number(positive=True),
                "spe_mean": number(positive=True)},
}


#: Nominal variation (:mod:`svfdi_stream.detect.nuisance`), when the signature has it; with condition channels
#: (nc of them, among the channels and not monitored) also the condition-indexed reference.
NOMINAL_VARIATION: dict[str, Any] = {"N": array("d", None), "eigenvalues": array(None, optional=True),
                                     "reject_conditions": boolean(optional=True)}
CONDITIONS: dict[str, Any] = {"conditions": names(bind="nc"), "center": array("nc"),
                              "spread": array("nc", positive=True), "B": array("d", None), "phi_mean": array(None),
                              "condition_range": array("nc", 2)}


def _nominal_variation(nv: Any, channels: list, ctx: Context) -> int:
    """Check the nominal-variation block; returns the number of condition channels."""
    if not isinstance(nv, dict):
        raise ctx.fail("nominal_variation", f"must be an object, not {type(nv).__name__}")
    _apply(NOMINAL_VARIATION, nv, "nominal_variation", ctx)
    if not nv.get("conditions"):
        return 0
    _apply(CONDITIONS, nv, "nominal_variation", ctx)
    cond = nv["conditions"]
    if not set(cond) <= set(channels) or len(cond) >= len(channels):
        raise ctx.fail("nominal_variation.conditions", "must name channels of the signature, leaving one to monitor")
    if len(nv["B"][0]) != 2 * len(cond) or len(nv["phi_mean"]) != 2 * len(cond):
        raise ctx.fail("nominal_variation.B", f"must have {2 * len(cond)} columns (two per condition channel)")
    return len(cond)


def validate(doc: Any, *, file: str | None = None) -> None:
    """Check a parsed signature document against :data:`SCHEMA`; one-line :class:`SignatureError` if not."""
    _scan(doc, file)
    ctx = Context(file)
    if not isinstance(doc, dict):
        raise ctx.fail("", "not a signature (not a JSON object)")
    _apply(SCHEMA, doc, "", ctx)
    if doc.get("nominal_variation") is not None:  # the features see the monitored channels only
        ctx.dims["p"] -= _nominal_variation(doc["nominal_variation"], doc["channels"], ctx)
    L, K, p = ctx.dims["L"], ctx.dims["K"], ctx.dims["p"]
    ctx.dims["pL"] = p * L
    feature = doc["config"]["feature"]
    block = 2 * L if feature == "subspace" else L
    if p * block * K > MAX_HANKEL_ENTRIES or (block + K - 1) * ctx.dims["decimate"] > MAX_SIZE:
        raise ctx.fail("config", f"a {p * L} x {K} Hankel window is larger than this package builds "
                       f"({MAX_HANKEL_ENTRIES} entries)")
    if ctx.dims["r"] > p * L:
        raise ctx.fail("config.rank", f"rank {ctx.dims['r']} exceeds the {p * L} Hankel rows")
    kind = doc["reference"].get("kind", feature)
    if kind != feature:
        raise ctx.fail("reference.kind", f"is {kind!r} but config.feature is {feature!r}")
    _apply(REFERENCES[feature], doc["reference"], "reference", ctx)
    if doc.get("modal") is not None:
        _modal(doc["modal"], ctx)
    tests = doc["thresholds"]["tests"]
    if "accumulated" in tests:
        _accumulated(doc, tests["accumulated"], ctx)
        return
    if doc.get("directions") is not None and "glr" not in tests:
        raise ctx.fail("thresholds.tests.glr", "is missing (the signature has fault directions)")
    _apply({"cusum": CUSUM}, tests, "thresholds.tests", ctx)
    if tests["cusum"].get("kind") == "directional":
        if doc.get("directions") is None:
            raise ctx.fail("thresholds.tests.cusum.kind", "is directional but the signature has no directions")
        array("q", positive=True).check(tests["cusum"].get("scale"), "thresholds.tests.cusum.scale", ctx)
    else:
        _apply({"center": number(), "spread": number(positive=True)}, tests["cusum"], "thresholds.tests.cusum", ctx)


def _modal(modal: dict, ctx: Context) -> None:
    """One column of J and Jp per mode and kind."""
    want = len(modal["frequency_hz"]) * len(modal.get("kinds") or ["frequency", "damping"])
    for key in ("J", "Jp"):
        if np.asarray(modal[key]).shape[1] != want:
            raise ctx.fail(f"modal.{key}", f"has {np.asarray(modal[key]).shape[1]} columns, expected {want} "
                           "(one per mode and kind)")


def _accumulated(doc: dict, test: Any, ctx: Context) -> None:
    """The accumulated GLR: its basis exists, its groups name existing components of its basis."""
    where = "thresholds.tests.accumulated"
    _apply_rule(ACCUMULATED, test, where, ctx)
    basis = doc.get("directions") if test["basis"] == "directions" else doc.get("modal")
    if basis is None:
        raise ctx.fail(f"{where}.basis", f"is {test['basis']} but the signature has no {test['basis']}")
    columns = np.asarray(basis["J"]).shape[1]
    groups = test["test"].get("groups")
    if (not isinstance(groups, list) or not groups
            or not all(isinstance(g, list) and g and all(isinstance(i, int) and not isinstance(i, bool)
                                                           and 0 <= i < columns for i in g) for g in groups)):
        raise ctx.fail(f"{where}.test.groups", f"must be non-empty lists of column numbers below {columns}")
    if sum(len(g) for g in groups) != ctx.dims["c"]:
        raise ctx.fail(f"{where}.test.lrv", f"has {ctx.dims['c']} components, the groups {sum(map(len, groups))}")
