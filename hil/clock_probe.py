"""Before a real-time run: can this machine hold the rate now? (issue 15: a real-time
``hil sim`` beside other work ended in ESTOP in 5 of 5 runs, which was right but a
surprise.)

The probe waits on the run's own real-time clock (same period, same spin) for a moment
with no work between the waits, and counts how late each wake was and how many periods
were skipped. That is the least a cycle will be late; the loop's own work (about 0.1-0.2
ms a cycle here) comes on top. It says plainly when the machine cannot hold the rate, and
that ``--lockstep`` runs the same stack without deadlines.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.clock import make_clock

#: How long the probe waits, s.
PROBE_S = 0.3
#: A wake later than this fraction of the period, at p99, means the rate cannot be held.
LATE_FRACTION = 0.2


@dataclass(frozen=True, slots=True)
class ClockProbe:
    """What the probe saw: periods waited, periods skipped, wake lateness p99 / max (s)."""

    period: float
    periods: int
    skipped: int
    late_p99: float
    late_max: float

    @property
    def holds(self) -> bool:
        """No period skipped, and p99 lateness within :data:`LATE_FRACTION` of a period."""
        return self.skipped == 0 and self.late_p99 <= LATE_FRACTION * self.period

    def verdict(self) -> str:
        """One line for the user."""
        rate = f"{1.0 / self.period:g} Hz"
        seen = (f"{self.periods} periods: wake late p99 {self.late_p99 * 1e6:.0f} µs, max"
                f" {self.late_max * 1e6:.0f} µs, {self.skipped} skipped")
        if self.holds:
            return f"clock check at {rate}: {seen}: the machine can hold the rate now"
        return (f"clock check at {rate}: {seen}: THIS MACHINE CANNOT HOLD {rate} RIGHT NOW"
                " (other work is taking the CPU): the run will likely stop on OVERRUN or a"
                " late sample, safely; `--lockstep` runs the same stack without deadlines")


def probe(period: float, spin: float | None = None, seconds: float = PROBE_S) -> ClockProbe:
    """Wait ``seconds`` on a real-time clock of ``period`` (and ``spin``) and measure it."""
    clock = make_clock("realtime", period, spin=spin)
    clock.start()
    n = max(1, round(seconds / period))
    late: list[float] = []
    skipped = 0
    for _ in range(n):
        tick = clock.wait()
        late.append(tick.jitter)
        skipped += tick.missed
    late.sort()
    p99 = late[min(len(late) - 1, int(0.99 * len(late)))]
    return ClockProbe(period, n, skipped, p99, late[-1])
