"""The loop clocks, with an injected time source (no wall-clock assertions)."""

from __future__ import annotations

import pytest
from fake_time import FakeTime

from hil.clock import LockstepClock, RealTimeClock, make_clock


def test_lockstep_ticks_are_exact_and_never_block() -> None:
    c = LockstepClock(1e-3)
    c.start()
    ticks = [c.wait() for _ in range(5)]
    assert [t.k for t in ticks] == [0, 1, 2, 3, 4]
    assert [t.deadline for t in ticks] == [k * 1e-3 for k in range(5)]
    assert all(t.missed == 0 and t.jitter == 0 for t in ticks)


def test_realtime_sleeps_then_spins_to_the_absolute_deadline() -> None:
    ft = FakeTime(record=True)
    c = RealTimeClock(1e-3, spin=2e-4, now=ft.now, sleep=ft.sleep, yield_=ft.spin_turn)
    c.start()
    t0 = ft.t
    first = c.wait()
    assert first.k == 0 and first.deadline == t0
    ft.t += 3e-4  # the cycle's work
    tick = c.wait()
    assert tick.k == 1
    assert tick.deadline == pytest.approx(t0 + 1e-3)
    assert tick.woke >= tick.deadline
    assert tick.jitter < 2e-6
    # one sleep of (remaining - spin), then short spin turns that release the GIL
    assert ft.sleeps == [pytest.approx(1e-3 - 3e-4 - 2e-4)]
    assert ft.spins > 0


def test_realtime_deadlines_do_not_drift() -> None:
    ft = FakeTime(record=True)
    c = RealTimeClock(1e-3, spin=1e-4, now=ft.now, sleep=ft.sleep, yield_=ft.spin_turn)
    c.start()
    t0 = ft.t
    for _ in range(1000):
        tick = c.wait()
        ft.t += 4e-4
    assert tick.deadline == pytest.approx(t0 + 999e-3, abs=1e-9)


def test_a_late_cycle_counts_missed_periods_and_skips_ahead() -> None:
    ft = FakeTime(record=True)
    c = RealTimeClock(1e-3, spin=1e-4, now=ft.now, sleep=ft.sleep, yield_=ft.spin_turn)
    c.start()
    t0 = ft.t
    c.wait()
    ft.t += 3.5e-3  # overran by 2.5 periods
    tick = c.wait()
    assert tick.missed == 2
    # cycles 1 and 2 are skipped, not burst through; cycle 3 (whose period we are in)
    # runs at once
    assert tick.k == 3
    assert tick.deadline == pytest.approx(t0 + 3e-3)
    assert 0 < tick.jitter < 1e-3
    nxt = c.wait()
    assert nxt.k == tick.k + 1 and nxt.missed == 0


def test_a_wait_descheduled_past_deadlines_skips_them_too() -> None:
    # On a loaded machine the process can lose its CPU in the sleep or the spin, for
    # longer than a period (under two CPU hogs: 8 ms every 12 ms). The tick must not come
    # back a period or more late as if on time: its sample is of a later instant.
    ft = FakeTime(record=True)
    stalls = iter([0.0, 8.3e-3])  # the second wait's sleep is descheduled for 8.3 ms

    def sleep(s: float) -> None:
        ft.sleep(s + next(stalls, 0.0))

    c = RealTimeClock(1e-3, spin=1e-4, now=ft.now, sleep=sleep, yield_=ft.spin_turn)
    c.start()
    t0 = ft.t
    c.wait()
    ft.t += 2e-4
    c.wait()  # cycle 1, on time (the stall is in the next one)
    ft.t += 2e-4
    tick = c.wait()  # cycle 2's wait wakes 8.3 ms late: cycles 2..9 have passed
    assert tick.missed == 8 and tick.k == 10
    assert tick.deadline == pytest.approx(t0 + 10e-3)
    assert 0 <= tick.jitter < 1e-3
    nxt = c.wait()
    assert nxt.k == 11 and nxt.missed == 0


def test_one_long_cycle_is_one_overrun_however_many_periods_it_skips() -> None:
    ft = FakeTime(record=True)
    c = RealTimeClock(1e-3, spin=1e-4, now=ft.now, sleep=ft.sleep, yield_=ft.spin_turn)
    c.start()
    first = c.wait()
    ft.t += 2.5e-3  # cycle 0's work takes 2.5 periods
    assert c.overran(first)  # asked as the loop comes back to wait
    after = c.wait()
    assert after.missed == 1 and after.k == 2  # cycle 1 is skipped, counted here...
    ft.t += 4e-4
    assert not c.overran(after)  # ...and the cycle after the skip, on time, did not overrun
    ft.t += 1e-3  # this one's work ends after the next deadline, by a fraction of a period
    assert c.overran(after)


def test_bad_configuration_is_named() -> None:
    with pytest.raises(ValueError, match="choose one of lockstep, realtime"):
        make_clock("wallclock", 1e-3)
    with pytest.raises(ValueError, match="period"):
        make_clock("lockstep", 0.0)
    with pytest.raises(ValueError, match="spin"):
        RealTimeClock(1e-3, spin=2e-3)


def test_spin_of_a_whole_period_never_sleeps() -> None:
    ft = FakeTime(record=True)
    c = RealTimeClock(1e-3, spin=1e-3, now=ft.now, sleep=ft.sleep, yield_=ft.spin_turn)
    c.start()
    t0 = ft.t
    for _ in range(5):
        tick = c.wait()
        assert tick.woke >= tick.deadline
        ft.t += 1e-4  # the cycle's work
    assert ft.sleeps == []
    assert ft.spins >= 4 * 800  # ~900 µs of spinning per period, 1 µs a turn
    assert tick.deadline == pytest.approx(t0 + 4e-3)


@pytest.mark.realtime
@pytest.mark.parametrize("spin", [4e-4, 1e-3])
def test_the_wait_does_not_starve_another_thread(spin: float) -> None:
    # A thread of the loop's process (an in-process rig on its own thread) that wakes up
    # while the loop spins must get the GIL at once, not after a switch interval.
    import statistics
    import sys
    import threading
    import time

    old = sys.getswitchinterval()
    sys.setswitchinterval(0.02)  # what it would wait for without the spin's releases
    lateness: list[float] = []
    stop = threading.Event()

    def other() -> None:
        while not stop.is_set():
            t0 = time.perf_counter()
            time.sleep(2e-4)  # releases the GIL; needs it back to go on
            lateness.append(time.perf_counter() - t0 - 2e-4)

    th = threading.Thread(target=other, daemon=True)
    clock = RealTimeClock(1e-3, spin=spin)
    try:
        th.start()
        clock.start()
        for _ in range(300):  # 0.3 s of cycles that only wait
            clock.wait()
    finally:
        stop.set()
        th.join(5.0)
        sys.setswitchinterval(old)
    assert len(lateness) >= 10
    # with the GIL held through the spin, the thread would come back after ~20 ms
    assert statistics.median(lateness) < 5e-3, statistics.median(lateness)
