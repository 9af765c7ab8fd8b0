"""Fractional powers of the fast terminal sliding surfaces.

The paper writes ``s^(q/p)`` with q, p positive odd integers and q < p. For real s that
is the real odd root, ``sig(s, r) = sign(s)·|s|^r`` with ``r = q/p`` (odd, monotone).

Its derivative, which (11), (12) and (36) need as ``(q/p)·s^(q/p - 1)``, is the *even*
function ``r·|s|^(r-1)`` (``q - p`` is even and ``p`` odd, so the real root of
``s^(q-p)`` is ``|s|^(q-p)``). With r < 1 it is unbounded at s = 0.

Guard (documented choice): ``|s|`` is replaced by ``max(|s|, eps)`` in that factor, so

    0 < r·max(|s|, eps)^(r-1) <= r·eps^(r-1)

for every finite s. With Table 1's r = 19/21 and the default eps = 1e-6 the bound is
``(19/21)·1e-6^(-2/21) ≈ 3.37``: the guard only acts for |s| < 1 µ(unit of s), where the
unguarded factor would otherwise grow without bound while multiplying ṡ.
"""

from __future__ import annotations

import math

#: Default floor of |s| inside the factor s^(r-1); see the module docstring.
DEFAULT_POW_EPS = 1e-6


def sig_pow(s: float, r: float) -> float:
    """Odd fractional power ``sign(s)·|s|^r`` (the paper's ``s^(q/p)``).

    Args:
        s: the base (any finite float).
        r: the exponent, r > 0.

    Returns:
        ``sign(s)·|s|^r``; 0.0 at s = 0; ±inf (never an exception) when the result
        overflows a float, so that a diverging loop trips on a non-finite output.
    """
    try:
        return math.copysign(math.pow(abs(s), r), s)
    except OverflowError:
        return math.copysign(math.inf, s)


def dpow_factor(s: float, r: float, eps: float = DEFAULT_POW_EPS) -> float:
    """Guarded derivative factor ``r·|s|^(r-1)`` of :func:`sig_pow` (the paper's
    ``(q/p)·s^(q/p - 1)``), with ``|s|`` floored at ``eps``.

    Returns a value in ``(0, r·eps^(r-1)]`` for r < 1; finite for every finite s.
    """
    a = abs(s)
    if a < eps:
        a = eps
    try:
        return r * math.pow(a, r - 1.0)
    except OverflowError:  # only possible for r > 1 and huge |s|
        return math.inf


def odd_ratio(q: int, p: int, name: str) -> float:
    """Validate that q/p is a ratio of positive odd integers with q < p; return q/p.

    Raises:
        ValueError: naming the parameter and what is allowed.
    """
    for label, v in (("q", q), ("p", p)):
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0 or v % 2 == 0:
            raise ValueError(
                f"{name}: {label} = {v!r}; q and p must be positive odd integers (paper, (10))"
            )
    if q >= p:
        raise ValueError(f"{name}: q/p = {q}/{p}; the paper requires q < p (terminal attractor)")
    return q / p
