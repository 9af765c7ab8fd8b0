"""The last stage before encoding: current saturation and a slew-rate limit.

Stops bypass the slew limit: zero current is always allowed at once.
"""

from __future__ import annotations

import math

from controller.checks import finite_positive

_isfinite = math.isfinite


class CommandLimiter:
    """Saturate a current request to ±limit and its change to ``slew_rate·period``.

    Args:
        slew_rate: largest |di/dt|, A/s (``inf`` disables the slew limit).
        period: control period, s.
    """

    __slots__ = ("_last", "_step", "period", "slew_rate")

    def __init__(self, slew_rate: float, period: float) -> None:
        if not (slew_rate > 0):
            raise ValueError(f"limits.slew_rate = {slew_rate!r} A/s: must be > 0 (or inf)")
        self.slew_rate = slew_rate
        self.period = finite_positive("CommandLimiter.period", period, unit="s")
        self._step = slew_rate * period
        self._last = 0.0

    def reset(self) -> None:
        """Forget the last output (it is 0 A)."""
        self._last = 0.0

    def apply(self, request: float, limit: float) -> tuple[float, bool]:
        """Limit one request, A. Returns ``(current, limited)``.

        A non-finite request becomes 0 A and counts as limited (the supervisor trips on
        it in the same cycle).
        """
        if not _isfinite(request):  # (NaN and ±inf)
            self._last = 0.0
            return 0.0, True
        out = request
        if out > limit:
            out = limit
        elif out < -limit:
            out = -limit
        last = self._last
        step = self._step
        if out > last + step:
            out = last + step
        elif out < last - step:
            out = last - step
        self._last = out
        return out, out != request

    def stop(self) -> float:
        """Zero current now (no slew limit on a stop); returns 0.0."""
        self._last = 0.0
        return 0.0
