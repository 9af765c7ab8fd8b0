"""The one check every parameter of this package shares: a finite number > 0 (or >= 0).

Parameter classes, controllers and the simulator call :func:`finite_positive` instead of
writing the test themselves, so every message has one shape and names what was wrong
and what is allowed::

    CartPoleParams.m_c = 0.0: must be a finite number > 0 kg
    Surface.beta = -1.0: must be a finite number >= 0

(``hil.config`` keeps its own check: it speaks of ``[section] key`` in a user's file.)
"""

from __future__ import annotations

import math


def finite_positive(name: str, value: object, *, allow_zero: bool = False,
                    unit: str = "") -> float:
    """Check that ``value`` is a finite real number > 0 (>= 0 with ``allow_zero``).

    Args:
        name: where the value lives, as ``Class.field`` (``"TanhGains.R"``); it leads the
            message.
        value: the value to check; ``int`` and ``float`` (numpy's float64 included) pass.
        allow_zero: accept 0 too.
        unit: the value's unit (``"s"``, ``"kg"``), appended to the bound in the message.

    Returns:
        ``value`` as a float, for callers that store it.

    Raises:
        ValueError: ``"<name> = <value!r>: must be a finite number > 0[ <unit>]"`` (``>= 0``
            with ``allow_zero``) for a non-number, NaN, ±inf or a value out of range.
    """
    # isinstance first: math.isfinite would raise TypeError on a str, and a user should
    # see the same ValueError for every kind of bad value.
    if isinstance(value, int | float) and math.isfinite(value) and (
        value >= 0 if allow_zero else value > 0
    ):
        return float(value)
    bound = ">= 0" if allow_zero else "> 0"
    suffix = f" {unit}" if unit else ""
    raise ValueError(f"{name} = {value!r}: must be a finite number {bound}{suffix}")
