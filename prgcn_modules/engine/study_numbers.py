"""A study's numbers: the spread over seeds, ties with the reference row, the seeds needed to
resolve a difference, whether a variant learnt (:mod:`prgcn_modules.engine.study`).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from typing import Any

from .study_catalogue import LEARN_MARGIN, RESOLVE_POINTS

# ---------------------------------------------------------------------------------------------
# the numbers: spread, ties, learning


def spread_of(values: Sequence[float]) -> float | None:
    """Sample standard deviation (ddof 1) of the seeds' values; None for one seed."""
    values = [float(v) for v in values]
    return statistics.stdev(values) if len(values) > 1 else None


def standard_error(values: Sequence[float], reference: Sequence[float]) -> float | None:
    """Standard error of the difference of two means, ``sqrt(s_a²/n_a + s_b²/n_b)`` (``s``: the
    sample std over seeds, ``n``: the number of seeds); None when either side has one seed."""
    mine, theirs = spread_of(values), spread_of(reference)
    if mine is None or theirs is None:
        return None
    return math.sqrt(mine**2 / len(values) + theirs**2 / len(reference))


def compare_to_reference(values: Sequence[float], reference: Sequence[float]) -> tuple[float, str]:
    """``(difference of means, verdict)`` of a variant against its reference, in points.

    The verdict is ``"better"`` / ``"worse"`` when the difference is larger than twice its
    standard error (:func:`standard_error`; for many seeds, a 95 % interval of the difference
    that excludes zero, for few seeds a looser test than that), ``"tie"`` when it is not, and
    ``"no verdict (1 seed)"`` when either side has a single seed (no spread to judge by). More
    seeds shrink the standard error, so the rule gets sharper with them.
    """
    delta = statistics.fmean(values) - statistics.fmean(reference)
    se = standard_error(values, reference)
    if se is None:
        return delta, "no verdict (1 seed)"
    if abs(delta) <= 2.0 * se:
        return delta, "tie"
    return delta, "better" if delta > 0 else "worse"


def seeds_needed(spread: float, reference_spread: float, difference: float) -> int:
    """Seeds per row (the same number on both sides) for which :func:`compare_to_reference`'s
    ``2·se`` comes down to ``difference`` points, given the two sample stds:
    ``n ≥ 4·(s_a² + s_b²)/δ²``, rounded up, and at least 2 (one seed gives no verdict)."""
    if difference <= 0:
        raise ValueError(f"difference must be > 0 points; got {difference!r}")
    needed = 4.0 * (spread**2 + reference_spread**2) / difference**2
    return max(2, math.ceil(needed - 1e-9))  # 1e-9: 28.000000000004 is 28 seeds, not 29


def resolution(
    values: Sequence[float],
    reference: Sequence[float],
    differences: Sequence[float] = RESOLVE_POINTS,
) -> dict[str, Any] | None:
    """What a comparison's seeds can tell apart; None when either side has one seed.

    Returns:
        ``{"seeds": [n_a, n_b], "standard_error": se, "resolvable": 2·se`` (the smallest
        difference of means the verdict calls better or worse with these seeds and spreads)
        ``, "seeds_needed": {"1": n, "2": n}}`` (per difference in ``differences``, points:
        :func:`seeds_needed` from the measured spreads).
    """
    se = standard_error(values, reference)
    if se is None:
        return None
    mine, theirs = spread_of(values) or 0.0, spread_of(reference) or 0.0
    return {
        "seeds": [len(values), len(reference)],
        "standard_error": se,
        "resolvable": 2.0 * se,
        "seeds_needed": {f"{d:g}": seeds_needed(mine, theirs, d) for d in differences},
    }


def has_learnt(values: Sequence[float], baseline: Sequence[float]) -> bool:
    """True when the mean over seeds beats the trivial baseline's mean by more than
    :data:`LEARN_MARGIN` points and more than the variant's spread."""
    margin = max(LEARN_MARGIN, spread_of(values) or 0.0)
    return statistics.fmean(values) - statistics.fmean(baseline) > margin
