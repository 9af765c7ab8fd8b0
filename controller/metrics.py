"""Performance indices of the paper, (37) and (38), and the extra ones we report.

All take uniformly or non-uniformly sampled arrays and integrate with the trapezoid rule.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def ise(t: ArrayLike, x: ArrayLike) -> float:
    """ISE = ∫ x² dτ over the record (37)."""
    ta = np.asarray(t, dtype=float)
    xa = np.asarray(x, dtype=float)
    return _trapz(xa * xa, ta)


def itae(t: ArrayLike, x: ArrayLike) -> float:
    """ITAE = ∫ τ·|x| dτ over the record (38), τ measured from the first sample."""
    ta = np.asarray(t, dtype=float)
    xa = np.asarray(x, dtype=float)
    return _trapz((ta - ta[0]) * np.abs(xa), ta)


def peak_abs(u: ArrayLike) -> float:
    """max |u|."""
    return float(np.max(np.abs(np.asarray(u, dtype=float))))


def rms(t: ArrayLike, u: ArrayLike) -> float:
    """Root mean square of u over the record, time-weighted."""
    ta = np.asarray(t, dtype=float)
    ua = np.asarray(u, dtype=float)
    span = float(ta[-1] - ta[0])
    return math.sqrt(_trapz(ua * ua, ta) / span) if span > 0 else float(abs(ua[0]))


def total_variation(u: ArrayLike) -> float:
    """Σ |u[k+1] - u[k]|: a chattering index (same unit as u; compare at equal sample rate)."""
    ua = np.asarray(u, dtype=float)
    return float(np.sum(np.abs(np.diff(ua))))


def settling_time(t: ArrayLike, x: ArrayLike, fraction: float = 0.02) -> float:
    """2 % settling time: the first time after which |x| stays within ``fraction``·max|x|.

    The band is relative to the largest excursion of the record (for x1 that is |x1(0)|;
    for the cart, which starts at 0, its peak travel). Returns 0.0 if x never leaves the
    band, and ``inf`` if it is still outside the band at the last sample.
    """
    ta = np.asarray(t, dtype=float)
    xa = np.abs(np.asarray(x, dtype=float))
    band = fraction * float(np.max(xa))
    outside = np.nonzero(xa > band)[0]
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == xa.size - 1:
        return math.inf
    return float(ta[last + 1] - ta[0])
