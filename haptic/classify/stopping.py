"""Stop when sure, simulated: score growing prefixes of a grasp, stop at the first whose top
posterior reaches a threshold P, and answer with that prefix's top object.

The rig (``collect --stop-when-sure``) and the evaluation's trade-off table both use
:func:`simulate_stop` on a :class:`PrefixTrace`, so the figures in the docs are those of the
rule the rig applies. A grasp that never reaches P runs the whole squeeze and is answered
from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ModelError

#: thresholds the trade-off table shows
THRESHOLDS = (0.5, 0.7, 0.8, 0.9, 0.95, 0.99)


@dataclass
class PrefixTrace:
    """One classifier's answers on growing prefixes of the same grasps."""

    fractions: np.ndarray  #: (F,) increasing squeeze fractions, the last normally 1.0
    top_p: np.ndarray  #: (n, F) the top posterior of each grasp at each fraction
    correct: np.ndarray  #: (n, F) bool: the top object is the grasp's object

    def __post_init__(self) -> None:
        self.fractions = np.asarray(self.fractions, dtype=np.float64)
        self.top_p = np.asarray(self.top_p, dtype=np.float64).reshape(-1, len(self.fractions))
        self.correct = np.asarray(self.correct, dtype=bool).reshape(self.top_p.shape)
        if len(self.fractions) == 0 or np.any(np.diff(self.fractions) <= 0):
            raise ModelError("a prefix trace needs increasing squeeze fractions")

    @classmethod
    def from_posteriors(
        cls, fractions, proba: np.ndarray, classes: list[str], truth: np.ndarray
    ) -> PrefixTrace:
        """``proba`` (F, n, k): posteriors over ``classes`` at each fraction; ``truth`` (n,)."""
        proba = np.asarray(proba, dtype=np.float64)
        names = np.asarray(classes, dtype=str)
        top = proba.argmax(2)  # (F, n)
        return cls(
            fractions,
            proba.max(2).T,
            (names[top] == np.asarray(truth, dtype=str)[None, :]).T,
        )

    @staticmethod
    def concat(traces: list[PrefixTrace]) -> PrefixTrace:
        """Traces over the same fractions (one per repetition) as one."""
        if not traces:
            raise ModelError("no prefix traces to join")
        return PrefixTrace(
            traces[0].fractions,
            np.concatenate([t.top_p for t in traces]),
            np.concatenate([t.correct for t in traces]),
        )


@dataclass
class StopResult:
    threshold: float
    accuracy: float  #: share of grasps answered right at their stop
    full_accuracy: float  #: share answered right from the whole squeeze
    mean_fraction: float  #: mean share of the squeeze run before stopping
    stopped_early: float  #: share of grasps stopped before the last fraction
    #: of the grasps stopped by the threshold (their top posterior reached it), the share
    #: answered wrong; calibrated when at most 1 - threshold
    wrong_stops: float
    n: int

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def simulate_stop(trace: PrefixTrace, threshold: float) -> StopResult:
    """Stop each grasp at the first fraction whose top posterior is >= ``threshold``."""
    if not 0.0 < threshold <= 1.0:
        raise ModelError(f"a stop threshold is in (0, 1], got {threshold}")
    n, f = trace.top_p.shape
    if n == 0:
        raise ModelError("no grasps in the prefix trace")
    sure = trace.top_p >= threshold
    reached = sure.any(1)
    stop = np.where(reached, sure.argmax(1), f - 1)
    rows = np.arange(n)
    right = trace.correct[rows, stop]
    return StopResult(
        threshold=float(threshold),
        accuracy=float(right.mean()),
        full_accuracy=float(trace.correct[:, -1].mean()),
        mean_fraction=float(trace.fractions[stop].mean()),
        stopped_early=float((stop < f - 1).mean()),
        wrong_stops=float((~right[reached]).mean()) if reached.any() else 0.0,
        n=int(n),
    )


def tradeoff(trace: PrefixTrace, thresholds=THRESHOLDS) -> list[StopResult]:
    return [simulate_stop(trace, p) for p in thresholds]
