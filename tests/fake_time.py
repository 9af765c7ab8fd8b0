"""A clock's time source for tests: it advances only when slept on, spun, or by hand.

Shared by the clock tests and the bridge tests that run a real-time loop on an injected
clock (``RealTimeClock(..., now=ft.now, sleep=ft.sleep, yield_=ft.spin_turn)``).
"""

from __future__ import annotations


class FakeTime:
    """A monotonic clock at 100 s that moves only when told to.

    Args:
        record: keep every sleep's length in :attr:`sleeps` (off for long runs, whose
            memory a test may be measuring).
    """

    def __init__(self, record: bool = False) -> None:
        self.t = 100.0
        self.sleeps: list[float] | None = [] if record else None
        self.spins = 0

    def now(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        if self.sleeps is not None:
            self.sleeps.append(s)
        self.t += max(0.0, s)

    def spin_turn(self) -> None:
        self.spins += 1
        self.t += 1e-6  # a spin turn takes a microsecond
