"""What the monitor produces, shared by every sink (MCAP, Rerun, Foxglove, JSON).

Symbols: a *window* is one Hankel matrix of the stream; ``t_ns`` is the log time of the window's last
sample in integer nanoseconds; ``sigma`` holds its r largest singular values (or, for the subspace
feature, the tangents of the principal angles), largest first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np


@dataclass(frozen=True)
class Hypothesis:
    """One isolation hypothesis: ``parameter`` drifted by ``drift`` (relative, -0.05 = -5 %)."""

    parameter: str
    score: float
    drift: float

    def to_json(self) -> dict[str, Any]:
        return {"parameter": self.parameter, "score": float(self.score), "drift": float(self.drift)}


#: How every display names the drift estimate it shows: the one made when the alarm was raised, or the
#: latest one (pooled over every window since the onset, so it moves while the alarm is raised).
DRIFT_LABELS = {"raised": "at raise", "cleared": "latest", "latest": "latest"}


def drift_text(drift: float) -> str:
    """A relative drift for people: ``-5.0%``; ``out of range`` when it would put the parameter at or below
    zero (a drift of -100 % or less, which no physical mass, spring or damper has) or is not a number.

    >>> drift_text(-0.05), drift_text(-2.253)
    ('-5.0%', 'out of range')
    """
    d = float(drift)
    return f"{d:+.1%}" if np.isfinite(d) and d > -1.0 else "out of range"


def hypothesis_text(h: Hypothesis, score_format: str = ".2f") -> str:
    """``k2 -5.0% (score 0.96)``: one hypothesis as the sinks and the CLI print it."""
    return f"{h.parameter} {drift_text(h.drift)} (score {h.score:{score_format}})"


@dataclass(frozen=True)
class ModeShift:
    """One identified mode's estimated change: relative ``frequency_shift`` and ``damping_shift`` (-0.008 =
    -0.8 %) of mode number ``mode`` (1-based, by nominal frequency ``frequency_hz``); ``score`` is how far its
    frequency fell below the least-fallen mode's, as a share of all the modes' falls (modes are reported by
    it, best first; :mod:`svfdi_stream.detect.modal` says why)."""

    mode: int
    frequency_hz: float
    frequency_shift: float
    damping_shift: float
    score: float

    def to_json(self) -> dict[str, Any]:
        return {"mode": int(self.mode), "frequency_hz": float(self.frequency_hz),
                "frequency_shift": float(self.frequency_shift), "damping_shift": float(self.damping_shift),
                "score": float(self.score)}


def describe_modes(modes: Sequence[ModeShift], top: int = 2) -> str:
    """The text of an alarm's modal isolation, shared by the sinks ("" without modes)."""
    return "; modes: " + ", ".join(
        f"mode {m.mode} ({m.frequency_hz:.3g} Hz) frequency {m.frequency_shift:+.2%} damping {m.damping_shift:+.0%}"
        f" (score {m.score:.2f})" for m in modes[:top]) if modes else ""


@dataclass(frozen=True)
class AlarmEvent:
    """An alarm raised or cleared at window ``window`` (time ``t_ns``).

    ``onset_ns`` is the estimated start of the change; ``isolation`` the ranking, best first; ``modes`` the
    identified modes' estimated shifts (modal isolation), best first.
    """

    kind: Literal["raised", "cleared"]
    t_ns: int
    window: int
    statistic: float
    threshold: float
    onset_ns: int | None = None
    isolation: tuple[Hypothesis, ...] = ()
    modes: tuple[ModeShift, ...] = ()


@dataclass(frozen=True)
class StreamEvent:
    """Something about the input stream itself: a time gap, a warning, recovered damage."""

    kind: Literal["gap", "warning"]
    t_ns: int
    message: str


@dataclass
class WindowBatch:
    """Per-window outputs of one ``update`` call (n windows).

    Attributes
    ----------
    t_ns : (n,) int64
    index : (n,) int64, running window number from 0
    sigma : (n, r) float64, the tracked feature values (singular values or principal-angle tangents)
    statistic : (n,) float64, the detection statistic
    threshold : (n,) float64, the alarm threshold in force
    alarm : (n,) bool, alarm state after this window
    scores : (n, q) float64 or None, isolation score per parameter (``parameters`` names the columns)
    hankel_sigma : (n, r_h) float64 or None, the r_h largest singular values of each window's data Hankel
        over its energy ‖H‖_F (whatever the feature); NaN rows for windows that held a NaN or inf sample
    """

    t_ns: np.ndarray
    index: np.ndarray
    sigma: np.ndarray
    statistic: np.ndarray
    threshold: np.ndarray
    alarm: np.ndarray
    scores: np.ndarray | None = None
    parameters: Sequence[str] = field(default_factory=tuple)
    hankel_sigma: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @staticmethod
    def empty(rank: int, parameters: Sequence[str] = (), hankel_rank: int | None = None) -> WindowBatch:
        q = len(parameters)
        return WindowBatch(
            t_ns=np.empty(0, np.int64),
            index=np.empty(0, np.int64),
            sigma=np.empty((0, rank)),
            statistic=np.empty(0),
            threshold=np.empty(0),
            alarm=np.empty(0, bool),
            scores=np.empty((0, q)) if q else None,
            parameters=tuple(parameters),
            hankel_sigma=None if hankel_rank is None else np.empty((0, hankel_rank)),
        )


class Sink(Protocol):
    """Where monitor outputs go. Every method may be called many times; ``close`` exactly once."""

    def on_samples(self, t_ns: np.ndarray, y: np.ndarray) -> None: ...

    def on_windows(self, batch: WindowBatch) -> None: ...

    def on_event(self, event: AlarmEvent | StreamEvent) -> None: ...

    def close(self) -> None: ...
