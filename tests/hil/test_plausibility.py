"""The sample plausibility check (``hil.plausibility``), pure: samples in, verdicts out."""

from __future__ import annotations

import math
import random

import pytest

from hil.plausibility import SamplePlausibility

T = 1e-3
Q_TH = 2 * math.pi / 10000  # the rig's encoders: 10000 counts a turn, 1 µm a count
Q_X = 1e-6


def check(stale: int = 3, time_error: float = 0.0) -> SamplePlausibility:
    return SamplePlausibility(period=T, theta_rate_max=20.0, theta_accel_max=2000.0,
                              x_rate_max=10.0, x_accel_max=300.0, theta_error=Q_TH,
                              x_error=Q_X, time_error=time_error, stale_periods=stale)


def quantised(v: float, q: float) -> float:
    return round(v / q) * q


def motion(k: int, a_th: float = 1500.0, a_x: float = 250.0) -> tuple[float, float]:
    """A swing whose accelerations peak just below the bounds: θ̈ = −a_th sin(ωt), and so
    on (ω = 100 rad/s: the rates peak at 15 rad/s and 2.5 m/s, below theirs)."""
    t, w = k * T, 100.0
    return a_th / w**2 * math.sin(w * t), a_x / w**2 * math.sin(w * t + 1.0)


def test_motion_within_the_bounds_is_never_refused() -> None:
    for seed in range(5):
        rng = random.Random(seed)
        p = check()
        off = rng.uniform(-1, 1)
        for k in range(3000):
            th, x = motion(k)
            assert p.accept(k, k * T, k * T, quantised(th + off, Q_TH), quantised(x, Q_X)), k
        assert p.rejects == 0 and p.reanchors == 1


def test_a_forged_step_is_refused_and_the_next_true_sample_accepted() -> None:
    p = check()
    for k in range(100):
        assert p.accept(k, k * T, k * T, *motion(k))
    th, x = motion(100)
    assert not p.accept(100, 100 * T, 100 * T, th + 0.1, x)  # the forged +0.1 rad (finding 2)
    assert p.accept(101, 101 * T, 101 * T, *motion(101))  # two periods after the last accepted
    assert p.rejects == 1
    # a cart step of 5 mm in a period is refused too (the cart moves ~0.3 mm here)
    assert not p.accept(102, 102 * T, 102 * T, motion(102)[0], motion(102)[1] + 0.005)
    assert p.rejects == 2


def test_a_small_forged_step_passes_and_the_bound_is_what_the_docstring_says() -> None:
    """Upright at rest: the acceleration bound is ½·A·T·2T + 2e·2 = A·T² + 4e."""
    p = check()
    for k in range(10):
        assert p.accept(k, k * T, k * T, 0.0, 0.0)
    bound = 2000.0 * T * T + 4 * Q_TH
    assert p.accept(10, 10 * T, 10 * T, 0.99 * bound, 0.0)
    p2 = check()
    for k in range(10):
        p2.accept(k, k * T, k * T, 0.0, 0.0)
    assert not p2.accept(10, 10 * T, 10 * T, 1.01 * bound, 0.0)


def test_a_slow_drift_beyond_the_rate_bound_is_refused() -> None:
    """A forgery that ramps with little acceleration passes the acceleration bound; the
    rate bound stops it (20 rad/s: 20 mrad a period plus the samples' error)."""
    p = check()
    th, refused = 0.0, None
    for k in range(2000):
        th += min(k, 30) * 1e-3  # the rate grows by 1 rad/s a period, to 30 rad/s
        if not p.accept(k, k * T, k * T, th, 0.0):
            refused = k
            break
    assert refused is not None and 20 <= refused <= 22


def test_the_first_sample_is_accepted_and_the_second_gets_the_rate_bound_only() -> None:
    p = check()
    assert p.accept(5, 5 * T, 5 * T, 1.0, 0.2)  # anything: nothing to compare it with
    assert p.reanchors == 1
    assert not p.accept(6, 6 * T, 6 * T, 1.0 + 0.03, 0.2)  # beyond 20 rad/s
    p = check()
    p.accept(5, 5 * T, 5 * T, 1.0, 0.2)
    assert p.accept(6, 6 * T, 6 * T, 1.0 + 0.019, 0.2)  # no slope yet: the rate bound only
    assert not p.accept(7, 7 * T, 7 * T, 1.0 + 0.019, 0.2)  # now the acceleration bound holds


@pytest.mark.parametrize("stale", [1, 3, 5])
def test_the_reference_is_given_up_only_after_more_than_stale_periods_misses(stale: int) -> None:
    """A jump is refused as long as the staleness trip has not fired (at most
    ``stale_periods`` cycles without an accepted sample, refused or missing); after one
    more it is the new reference (the supervisor has tripped by then, if the drive could
    be enabled)."""
    p = check(stale)
    for k in range(10):
        p.accept(k, k * T, k * T, 0.0, 0.0)
    for j in range(stale):  # refused jumps and missing samples both count
        if j % 2:
            p.missed()
        else:
            assert not p.accept(10 + j, (10 + j) * T, (10 + j) * T, 1.0, 0.0)
    assert not p.accept(10 + stale, (10 + stale) * T, (10 + stale) * T, 1.0, 0.0)  # judged
    assert p.reanchors == 1
    assert p.accept(11 + stale, (11 + stale) * T, (11 + stale) * T, 1.0, 0.0)  # a new one
    assert p.reanchors == 2
    assert p.accept(12 + stale, (12 + stale) * T, (12 + stale) * T, 1.0, 0.0)  # judged by it


def test_the_angle_wraps_at_pi() -> None:
    p = check()
    th = math.pi - 0.004
    for k in range(10):  # through the wrap at 4 rad/s
        assert p.accept(k, k * T, k * T, math.remainder(th + 0.004 * k, 2 * math.pi), 0.0), k
    assert p.rejects == 0


def _real_time(events: dict[int, tuple[float, float, float]],
               stamps: bool = True) -> list[bool]:
    """The cart at 3 m/s, the pole still, 30 cycles: ``events`` maps a cycle to (how late
    it sampled, how much later its frame was stamped, a forged step of θ). The bus's
    clock is the epoch's; the sensor answers 0.2 ms after sampling."""
    p = check(time_error=0.1e-3)
    out = []
    for k in range(30):
        late, stall, forged = events.get(k, (0.0, 0.0, 0.0))
        d = k * T
        stamp = 1.8e9 + d + late + 0.2e-3 + stall if stamps else d
        out.append(p.accept(k, d, stamp, forged, 3.0 * (d + late)))
    return out


def test_a_real_time_sample_is_judged_between_its_deadline_and_its_timestamp() -> None:
    """A cycle that woke 0.8 ms late sampled 0.8 ms late (the cart 2.4 mm further): its
    timestamp says so, and it is plausible, where its deadline alone would refuse it. A
    sensor that stalled 5 ms between sampling and sending: the stamp is late, the deadline
    right; both that sample and the next are plausible. A forged step is refused in
    either case, and in an undisturbed cycle the bound is as tight as in lockstep."""
    assert all(_real_time({10: (0.8e-3, 0.0, 0.0)}))
    assert not all(_real_time({10: (0.8e-3, 0.0, 0.0)}, stamps=False))
    assert all(_real_time({10: (0.0, 5e-3, 0.0)}))
    # a stall of 45 ms (a loaded machine): its time uncertain by 5 ms at most, still room
    assert all(_real_time({10: (0.0, 45e-3, 0.0)}))
    assert _real_time({10: (0.0, 45e-3, 0.25)}).count(False) == 1
    assert _real_time({10: (0.0, 0.0, 0.1)}).count(False) == 1
    assert _real_time({10: (0.8e-3, 0.0, 0.1)}).count(False) == 1
    assert _real_time({10: (0.0, 5e-3, 0.2)}).count(False) == 1
    # undisturbed: A·T² + 4·(e + V·time_error) = 12.5 mrad
    assert not _real_time({10: (0.0, 0.0, 0.014)})[10]
    assert _real_time({10: (0.0, 0.0, 0.011)})[10]  # (and the truth after it looks a step)


def test_a_step_of_the_bus_clock_is_no_late_sample() -> None:
    """The bus's clock steps 1 s ahead, or back: the samples are judged by their
    deadlines across the step (nothing refused, a forged step still is), and the least
    lateness is learnt anew, so the bounds are tight again at once."""
    for jump in (1.0, -1.0):
        p = check(time_error=0.1e-3)
        verdicts = []
        for k in range(40):
            d = k * T
            stamp = 1.8e9 + d + 0.2e-3 + (jump if k >= 10 else 0.0)
            verdicts.append(p.accept(k, d, stamp, 0.1 if k == 20 else 0.0, 3.0 * d))
        assert verdicts.count(False) == 1 and not verdicts[20], (jump, verdicts)
    p = check(time_error=0.1e-3)
    assert p.accept(0, 0.0, math.nan, 0.0, 0.0) and p.accept(1, T, math.nan, 0.0, 0.0)
    assert not p.accept(2, 2 * T, math.nan, 0.1, 0.0)  # no timestamp: by the deadline


def test_bad_bounds_are_named() -> None:
    with pytest.raises(ValueError, match=r"theta_rate_max = 0\.0: must be finite and > 0"):
        SamplePlausibility(period=T, theta_rate_max=0.0, theta_accel_max=1.0, x_rate_max=1.0,
                           x_accel_max=1.0, theta_error=1e-3, x_error=1e-6, stale_periods=3)
    with pytest.raises(ValueError, match="stale_periods = 0"):
        SamplePlausibility(period=T, theta_rate_max=1.0, theta_accel_max=1.0, x_rate_max=1.0,
                           x_accel_max=1.0, theta_error=1e-3, x_error=1e-6, stale_periods=0)


def test_a_sample_at_its_deadline_is_judged_as_accept_with_the_deadline_as_stamp() -> None:
    # the loop's lockstep path: the same verdicts, counts and reference, bit for bit, as
    # accept(k, d, d, ...) over a long stream of motion, forged steps, lost samples,
    # skipped periods and gaps past the staleness limit (the least-lateness block's
    # turnover, 500 samples, included)
    r = random.Random(11)
    a, b = check(), check()
    k = 0
    verdicts = 0
    for _ in range(3000):
        k += 1 if r.random() < 0.97 else r.randint(2, 6)  # skipped periods, now and then
        if r.random() < 0.03:  # lost samples: now and then more than stale_periods
            for _ in range(1 if r.random() < 0.8 else 4):
                a.missed()
                b.missed()
            continue
        th, x = motion(k)
        th, x = quantised(th, Q_TH), quantised(x, Q_X)
        if r.random() < 0.02:  # a forged step
            th += r.choice((-1, 1)) * r.uniform(0.001, 0.2)
        d = 12.5 + k * T
        got = a.accept_at_deadline(k, d, th, x)
        assert got is b.accept(k, d, d, th, x)
        verdicts += got
        assert (a.rejects, a.reanchors, a._ref, a._misses) == (
            b.rejects, b.reanchors, b._ref, b._misses)
    assert a.rejects > 20 and a.reanchors > 1 and verdicts > 2000  # every branch was taken
