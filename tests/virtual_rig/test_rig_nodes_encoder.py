"""The encoder node: counts through the profile's sensor model, judged and converted as
the host does (FrameReceiver, then the drivers' calibration built from the profile's
numbers, written out here independently), agree with the plant's truth within a count."""

from __future__ import annotations

import math
from dataclasses import replace

import can
import pytest

from drivers.calibration import AngleCalibration, CartCalibration
from drivers.protocol import EncoderStatus
from virtual_rig.nodes import EncoderNode, angle_calibration, profile_calibration
from virtual_rig.probe import LockstepSession
from virtual_rig.profiles import load_profile


def _angle_error(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


def test_rig_profile_counts_to_si_equal_truth_within_one_count() -> None:
    profile = load_profile("rig")
    s = profile.sensors
    assert (s.angle_sign, s.angle_offset_counts, s.position_offset_counts) == (-1, 5000, 400000)
    # The host's calibration, from the profile's documented numbers (not from the rig).
    angle = AngleCalibration(counts_per_rev=s.counts_per_rev, sign=s.angle_sign,
                             zero_counts=s.angle_offset_counts - s.counts_per_rev)  # fmt: skip
    cart = CartCalibration(
        counts_per_metre=s.counts_per_m, sign=s.position_sign, zero_counts=s.position_offset_counts
    )
    # A swing through large angles (the pole falls from near upright) and cart motion.
    with LockstepSession("rig", initial=(0.4, 0.0, -0.05, 0.1)) as session:
        truth = session.rig.record_truth()
        checked = 0
        for k in range(600):
            enable = k >= 3  # shutdown, switch on at cycle 2, enable operation from 3
            frame = session.cycle(round(300 * math.sin(0.02 * k)) if enable else 0,
                                  enable=enable, switch_on=k >= 2)
            assert frame is not None, f"no ENCODER answered SYNC {k}"
            state = truth.states[-1]
            assert truth.cycles[-1] == k
            theta = angle.to_rad(frame.angle_counts)
            x = cart.to_m(frame.cart_counts)
            assert _angle_error(theta, state.theta) <= angle.rad_per_count
            assert abs(x - state.x) <= 1.0 / cart.counts_per_metre
            checked += 1
        assert session.probe.health.rejected == 0
        assert max(abs(st.theta) for st in truth.states) > 2.0  # it really swung round
    assert checked == 600


def test_raw_counts_carry_the_profiles_sign_offset_and_wrap() -> None:
    profile = load_profile("rig")
    node = EncoderNode(profile.sensors, lambda: (0.0, 0.0))
    # Upright reads 5000 counts, i.e. -5000 after the DBC's reduction into -5000..4999.
    assert node.counts(0.0, 0.0) == (0, -5000, 400000)
    # Hanging down reads 0: the incremental encoder zeroed at power-up, pole hanging.
    assert node.counts(math.pi, 0.0)[1] == 0
    # angle_sign = -1: a positive θ (towards -x) lowers the count.
    assert node.counts(0.01, 0.0)[1] == 5000 - round(0.01 * 10000 / (2 * math.pi))
    assert node.counts(0.0, 0.25)[2] == 400000 + 250000
    assert all(-5000 <= node.counts(th, 0.0)[1] <= 4999 for th in (-3.14, -1.0, 2.0, 3.1415))


def test_profile_calibration_inverts_the_sensor_model() -> None:
    for name in ("rig", "paper"):
        profile = load_profile(name)
        cal = profile_calibration(profile)
        node = EncoderNode(profile.sensors, lambda: (0.0, 0.0))
        for theta, x in ((0.3, -0.1), (-2.5, 0.39), (math.pi, 0.0)):
            _, a, c = node.counts(theta, x)
            th_m, x_m = cal.measurement(a, c)
            assert _angle_error(th_m, theta) <= 0.5 * cal.angle.rad_per_count + 1e-12
            assert abs(x_m - x) <= 0.5 / cal.cart.counts_per_metre + 1e-12
        assert cal.drive.force_constant_N_per_A == profile.actuator.K_f


def test_angle_offsets_beyond_one_turn_reduce_to_the_same_pose() -> None:
    sensors = replace(load_profile("rig").sensors, angle_offset_counts=5000 + 3 * 10000)
    assert angle_calibration(sensors) == angle_calibration(load_profile("rig").sensors)


def test_noise_is_seeded_and_bounded_in_distribution() -> None:
    sensors = replace(
        load_profile("rig").sensors, angle_noise_std_counts=2.0, position_noise_std_counts=3.0
    )
    a = EncoderNode(sensors, lambda: (0.1, 0.0), seed=5)
    b = EncoderNode(sensors, lambda: (0.1, 0.0), seed=5)
    c = EncoderNode(sensors, lambda: (0.1, 0.0), seed=6)
    draws_a = [a.counts(0.1, 0.0) for _ in range(400)]
    assert draws_a == [b.counts(0.1, 0.0) for _ in range(400)]
    assert draws_a != [c.counts(0.1, 0.0) for _ in range(400)]
    carts = [d[2] - 400000 for d in draws_a]
    mean = sum(carts) / len(carts)
    std = math.sqrt(sum((v - mean) ** 2 for v in carts) / len(carts))
    assert abs(mean) < 0.6 and 2.4 < std < 3.6


def test_non_finite_or_out_of_range_samples_set_the_error_bits() -> None:
    node = EncoderNode(load_profile("rig").sensors, lambda: (0.0, 0.0))
    status, angle, cart = node.counts(math.nan, math.inf)
    assert status == EncoderStatus.ANGLE_ERROR | EncoderStatus.CART_ERROR
    assert (angle, cart) == (0, 0)
    status, _, _ = node.counts(0.0, 9.0)  # 9 m is beyond the 24-bit field at 1 µm/count
    assert status == EncoderStatus.CART_ERROR
    # a diverged simulation: finite, but too large for any count (OverflowError inside)
    status, angle, cart = node.counts(1e306, 1e303)
    assert status == EncoderStatus.ANGLE_ERROR | EncoderStatus.CART_ERROR
    assert (angle, cart) == (0, 0)


def test_a_cart_offset_outside_the_field_is_a_clear_error() -> None:
    sensors = replace(load_profile("rig").sensors, position_offset_counts=1 << 24)
    with pytest.raises(ValueError, match=r"\[sensors\].*zero_counts"):
        EncoderNode(sensors, lambda: (0.0, 0.0))


def test_each_answer_echoes_the_sync_cycle_and_advances_its_own_counter() -> None:
    with LockstepSession("paper") as session:
        frames = [session.cycle() for _ in range(40)]
    assert all(f is not None for f in frames)
    assert [f.cycle for f in frames if f] == [k % 256 for k in range(40)]
    assert [f.counter for f in frames if f] == [k % 16 for k in range(40)]
    assert session.probe.sync_mismatch == session.probe.missing == 0


@pytest.mark.parametrize("forged", [
    {"is_extended_id": True, "data": b"\x05"},      # a foreign 29-bit frame with SYNC's id
    {"is_remote_frame": True, "dlc": 1, "data": b""},  # a remote request for SYNC
    {"is_error_frame": True, "data": b"\x05"},
    {"is_fd": True, "data": b"\x05"},
    {"data": b"\x05\x00"},                          # the wrong length
])
def test_the_encoder_answers_no_frame_but_a_classic_base_sync(forged: dict[str, object]) -> None:
    profile = load_profile("rig")
    node = EncoderNode(profile.sensors, lambda: (0.0, 0.0))
    sent: list[can.Message] = []
    node._send = lambda m, at=None: sent.append(m)  # type: ignore[assignment]
    node.on_frame(can.Message(arbitration_id=0x080, **forged), 0.0)  # type: ignore[arg-type]
    assert sent == [] and node.samples == 0
    assert node.health.rejected == 1  # refused, and counted (its type or its length)
    node.on_frame(can.Message(arbitration_id=0x080, is_extended_id=False, data=b"\x05"), 0.0)
    assert len(sent) == 1 and node.samples == 1  # the genuine SYNC is answered
