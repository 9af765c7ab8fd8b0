"""Calibration counts ↔ SI: round trips, sign, offset, wrap, and config errors."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from drivers.calibration import (
    AngleCalibration,
    CartCalibration,
    DriveCalibration,
    RigCalibration,
    amps_to_mA,
    mA_to_amps,
    wrap_angle,
)
from drivers.protocol import ANGLE_COUNTS_MAX, ANGLE_COUNTS_MIN, CART_COUNTS_MAX, CART_COUNTS_MIN

angle_cals = st.builds(
    AngleCalibration,
    counts_per_rev=st.integers(2, 65536),
    sign=st.sampled_from([1, -1]),
    zero_counts=st.integers(ANGLE_COUNTS_MIN, ANGLE_COUNTS_MAX),
)
cart_cals = st.builds(
    CartCalibration,
    counts_per_metre=st.floats(10.0, 1e7),
    sign=st.sampled_from([1, -1]),
    zero_counts=st.integers(-100_000, 100_000),
)


def angular_distance(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


# -- angle ------------------------------------------------------------------------------


def test_angle_zero_sign_and_quarter_turns() -> None:
    cal = AngleCalibration(counts_per_rev=10000, sign=1, zero_counts=300)
    assert cal.to_rad(300) == 0.0
    assert cal.to_rad(300 + 2500) == pytest.approx(math.pi / 2)
    assert cal.to_rad(300 - 2500) == pytest.approx(-math.pi / 2)
    flipped = AngleCalibration(counts_per_rev=10000, sign=-1, zero_counts=300)
    # The encoder counting the other way round: the same count is the mirrored angle.
    assert flipped.to_rad(300 + 2500) == pytest.approx(-math.pi / 2)
    assert flipped.to_counts(math.pi / 2) == 300 - 2500


def test_angle_wraps_to_open_minus_pi_closed_pi() -> None:
    cal = AngleCalibration(counts_per_rev=10000, zero_counts=-20)
    assert cal.to_rad(-20 + 5000) == math.pi
    assert cal.to_rad(-20 - 5000) == math.pi  # −π is the same pose and is excluded
    assert cal.to_rad(-20 + 10000) == 0.0
    assert cal.to_rad(-20 + 5001) == pytest.approx(-math.pi + 2 * math.pi / 10000)
    assert cal.to_rad(-20 + 3 * 10000 + 1) == pytest.approx(2 * math.pi / 10000)


def test_angle_to_counts_reduces_into_the_field_window() -> None:
    cal = AngleCalibration(counts_per_rev=10000, zero_counts=4000)
    # 4000 + 2500 = 6500 is past cpr/2, so the node sends it as 6500 − 10000.
    assert cal.to_counts(math.pi / 2) == -3500
    assert cal.to_counts(math.pi / 2 + 4 * math.pi) == -3500
    assert cal.to_counts(-math.pi) == -1000
    centred = AngleCalibration(counts_per_rev=10000)
    # +π and −π are one pose; the window -5000..4999 holds it as -5000.
    assert centred.to_counts(math.pi) == centred.to_counts(-math.pi) == -5000


@given(cal=angle_cals, counts=st.integers(-(10**9), 10**9))
def test_angle_counts_to_rad_to_counts_is_the_same_pose(cal: AngleCalibration, counts: int) -> None:
    theta = cal.to_rad(counts)
    assert -math.pi < theta <= math.pi
    back = cal.to_counts(theta)
    half = cal.counts_per_rev // 2
    assert -half <= back < cal.counts_per_rev - half
    assert (back - counts) % cal.counts_per_rev == 0
    assert ANGLE_COUNTS_MIN <= back <= ANGLE_COUNTS_MAX


@given(cal=angle_cals, theta=st.floats(-50.0, 50.0))
def test_angle_rad_to_counts_to_rad_within_half_a_count(
    cal: AngleCalibration, theta: float
) -> None:
    back = cal.to_rad(cal.to_counts(theta))
    assert angular_distance(back, theta) <= cal.rad_per_count / 2 + 1e-12


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_angle_to_counts_refuses_non_finite(bad: float) -> None:
    with pytest.raises(ValueError, match="non-finite angle"):
        AngleCalibration(counts_per_rev=10000).to_counts(bad)


@pytest.mark.parametrize(
    ("theta", "expected"),
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3 * math.pi, math.pi),
        (2 * math.pi + 0.25, 0.25),
        (-2 * math.pi - 0.25, -0.25),
    ],
)
def test_wrap_angle(theta: float, expected: float) -> None:
    assert wrap_angle(theta) == pytest.approx(expected, abs=1e-12)


def test_wrap_angle_of_nan_is_nan() -> None:
    assert math.isnan(wrap_angle(math.nan)) and math.isnan(wrap_angle(math.inf))


# -- cart -------------------------------------------------------------------------------


def test_cart_micrometre_encoder_range_sign_and_offset() -> None:
    cal = CartCalibration(counts_per_metre=1e6, sign=-1, zero_counts=12_345)
    assert cal.to_m(12_345) == 0.0
    assert cal.to_m(12_345 - 500_000) == pytest.approx(0.5)  # counts fall as x rises
    assert cal.to_counts(-0.5) == 12_345 + 500_000
    assert cal.to_counts(0.5) >= CART_COUNTS_MIN and cal.to_counts(-0.5) <= CART_COUNTS_MAX


@given(cal=cart_cals, counts=st.integers(CART_COUNTS_MIN, CART_COUNTS_MAX))
def test_cart_counts_round_trip_exactly(cal: CartCalibration, counts: int) -> None:
    assert cal.to_counts(cal.to_m(counts)) == counts


@given(cal=cart_cals, x=st.floats(-1.0, 1.0))
def test_cart_metres_round_trip_within_half_a_count(cal: CartCalibration, x: float) -> None:
    back = cal.to_m(cal.to_counts(x))
    assert abs(back - x) <= 0.5 / cal.counts_per_metre * (1 + 1e-9)


def test_cart_rounds_to_nearest_ties_to_even() -> None:
    cal = CartCalibration(counts_per_metre=2.0)
    assert [cal.to_counts(x) for x in (0.25, 0.75, 1.0, -0.25)] == [0, 2, 2, 0]


def test_cart_to_counts_refuses_non_finite() -> None:
    with pytest.raises(ValueError, match="non-finite position"):
        CartCalibration(counts_per_metre=1e6).to_counts(math.nan)


# -- drive ------------------------------------------------------------------------------


def test_force_current_and_mA() -> None:
    drive = DriveCalibration(force_constant_N_per_A=25.0, sign=-1)
    assert drive.current_for_force(50.0) == -2.0
    assert drive.force_for_current(-2.0) == 50.0
    assert drive.force_to_mA(50.0) == (-2000, False)
    assert drive.mA_to_force(-2000) == pytest.approx(50.0)
    assert drive.force_to_mA(25.0 * 40.0) == (-32768, True)  # 40 A does not fit
    assert drive.force_to_mA(math.nan) == (0, True)


@given(force=st.floats(-500.0, 500.0), kf=st.floats(1.0, 100.0), sign=st.sampled_from([1, -1]))
def test_force_to_mA_round_trip_within_half_a_milliamp(force: float, kf: float, sign: int) -> None:
    drive = DriveCalibration(force_constant_N_per_A=kf, sign=sign)
    mA, clamped = drive.force_to_mA(force)
    assume(not clamped)
    assert abs(drive.mA_to_force(mA) - force) <= 0.0005 * kf * (1 + 1e-9)


def test_amps_to_mA() -> None:
    assert amps_to_mA(1.2345) == (1234, False)  # nearest mA (1234.5 is not exact in binary)
    assert amps_to_mA(-0.0015) == (-2, False)  # tie to even
    assert amps_to_mA(40.0) == (32767, True)
    assert amps_to_mA(-math.inf) == (-32768, True)
    assert mA_to_amps(-1500) == -1.5


# -- configuration errors ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field", "allowed"),
    [
        ({"counts_per_rev": 0}, "counts_per_rev", "2..65536"),
        ({"counts_per_rev": -10000}, "counts_per_rev", "2..65536"),
        ({"counts_per_rev": 70000}, "counts_per_rev", "2..65536"),
        ({"counts_per_rev": 10000.0}, "counts_per_rev", "integer"),
        ({"counts_per_rev": True}, "counts_per_rev", "integer"),
        ({"counts_per_rev": 4096, "sign": 0}, "sign", "+1 or -1"),
        ({"counts_per_rev": 4096, "sign": 2}, "sign", "+1 or -1"),
        ({"counts_per_rev": 4096, "sign": 1.0}, "sign", "+1 or -1"),
        ({"counts_per_rev": 4096, "sign": True}, "sign", "+1 or -1"),
        ({"counts_per_rev": 4096, "zero_counts": 40000}, "zero_counts", "-32768..32767"),
    ],
)
def test_angle_config_errors_name_field_and_allowed_values(
    kwargs: dict[str, Any], field: str, allowed: str
) -> None:
    with pytest.raises(ValueError) as info:
        AngleCalibration(**kwargs)
    message = str(info.value)
    assert f"AngleCalibration.{field}" in message
    assert allowed in message


@pytest.mark.parametrize("value", [0, -1e6, math.nan, math.inf, "1e6", None])
def test_cart_config_errors(value: Any) -> None:
    with pytest.raises(ValueError, match=r"CartCalibration\.counts_per_metre must be a finite"):
        CartCalibration(counts_per_metre=value)


@pytest.mark.parametrize("value", [0.0, -3.0, math.nan, -math.inf])
def test_drive_config_errors(value: float) -> None:
    with pytest.raises(ValueError, match=r"DriveCalibration\.force_constant_N_per_A"):
        DriveCalibration(force_constant_N_per_A=value)


def test_calibration_is_frozen() -> None:
    cal = AngleCalibration(counts_per_rev=4096)
    with pytest.raises(AttributeError):
        cal.sign = -1  # type: ignore[misc]


GOOD_CONFIG: dict[str, Any] = {
    "angle": {"counts_per_rev": 10000, "sign": -1, "zero_counts": 17},
    "cart": {"counts_per_metre": 1e6, "sign": 1, "zero_counts": -250},
    "drive": {"force_constant_N_per_A": 22.5},
}


def test_rig_calibration_from_mapping_and_measurement() -> None:
    rig = RigCalibration.from_mapping(GOOD_CONFIG)
    assert rig.angle == AngleCalibration(10000, -1, 17)
    assert rig.drive.sign == 1
    theta, x = rig.measurement(17 - 2500, 250_000 - 250)
    assert theta == pytest.approx(math.pi / 2)
    assert x == pytest.approx(0.25)


@pytest.mark.parametrize(
    ("config", "fragment"),
    [
        ({"angle": GOOD_CONFIG["angle"], "cart": GOOD_CONFIG["cart"]}, "missing ['drive']"),
        ({**GOOD_CONFIG, "encoder": {}}, "unknown ['encoder']"),
        ({**GOOD_CONFIG, "drive": 22.5}, "calibration.drive must be a table"),
        (
            {**GOOD_CONFIG, "cart": {"counts_per_meter": 1e6}},
            "calibration.cart: unknown key(s) ['counts_per_meter']",
        ),
        ({**GOOD_CONFIG, "angle": {"sign": 1}}, "calibration.angle: "),
        (
            {**GOOD_CONFIG, "angle": {"counts_per_rev": 0}},
            "calibration.angle: AngleCalibration.counts_per_rev must be",
        ),
    ],
)
def test_rig_calibration_config_errors(config: dict[str, Any], fragment: str) -> None:
    with pytest.raises(ValueError) as info:
        RigCalibration.from_mapping(config)
    assert fragment in str(info.value)


def test_half_turn_is_exactly_pi_for_any_even_counts_per_rev() -> None:
    # 13·2π/26 rounds to just above π in floating point; the wrap is (−π, π].
    from drivers.calibration import AngleCalibration

    for cpr in (2, 26, 10000, 65536):
        assert AngleCalibration(counts_per_rev=cpr).to_rad(cpr // 2) == math.pi
