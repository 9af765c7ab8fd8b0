"""Calibration: the only place where wire counts become SI units and back.

Conventions (the paper's, see DESIGN.md): θ in rad from upright, positive when the pole
leans towards −x, wrapped to (−π, π]; cart position x_c in m from the track centre,
positive towards +x; force u in N on the cart, positive towards +x. Encoders and the
drive have their own directions and zeros; ``sign`` and ``zero_counts`` map them:

* ``θ = wrap(sign · (counts − zero_counts) · 2π / counts_per_rev)``
* ``x_c = sign · (counts − zero_counts) / counts_per_metre``
* ``i = sign · u / K_f``  (A), sent with 1 mA resolution.

Rounding: SI → counts (and A → mA) rounds to the nearest integer, ties to even (Python's
``round``), so the error is at most half a count; counts → SI is exact up to float
rounding. SI → counts of a non-finite value raises ValueError (there is no count for
NaN); the current path, which must never raise, saturates instead (:func:`amps_to_mA`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from drivers.codec import saturating_round
from drivers.protocol import (
    ANGLE_COUNTS_MAX,
    ANGLE_COUNTS_MIN,
    ANGLE_COUNTS_PER_REV_MAX,
    CART_COUNTS_MAX,
    CART_COUNTS_MIN,
    CURRENT_MA_MAX,
    CURRENT_MA_MIN,
)

_TWO_PI = 2.0 * math.pi


def wrap_angle(theta_rad: float) -> float:
    """Wrap an angle to (−π, π] rad; non-finite input comes back unchanged (NaN)."""
    wrapped = math.remainder(theta_rad, _TWO_PI) if math.isfinite(theta_rad) else math.nan
    # math.remainder gives [−π, π]; −π and π are the same pose, and the interval is open
    # at −π.
    return math.pi if wrapped == -math.pi else wrapped


def amps_to_mA(current_A: float) -> tuple[int, bool]:
    """Convert a current in A to the wire's mA, saturating; never raises.

    Args:
        current_A: current in A; NaN gives 0 mA, ±inf the limit.

    Returns:
        ``(mA in -32768..32767, clamped)``.
    """
    return saturating_round(current_A * 1000.0, CURRENT_MA_MIN, CURRENT_MA_MAX)


def mA_to_amps(current_mA: int) -> float:
    """Convert a wire current in mA to A."""
    return current_mA * 0.001


def _fail(owner: str, field: str, expected: str, value: object) -> ValueError:
    return ValueError(f"{owner}.{field} must be {expected}, got {value!r}")


def _require_int(owner: str, field: str, value: object, lo: int, hi: int) -> None:
    # bool is an int subclass; True as a count is a config typo, not a number.
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
        raise _fail(owner, field, f"an integer in {lo}..{hi}", value)


def _require_sign(owner: str, value: object) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value not in (1, -1):
        raise _fail(owner, "sign", "+1 or -1", value)


def _require_positive_finite(owner: str, field: str, value: object) -> None:
    if (
        not isinstance(value, int | float)
        or isinstance(value, bool)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise _fail(owner, field, "a finite number > 0", value)


def _require_finite(owner: str, what: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{owner}: cannot convert non-finite {what} {value!r} to counts")


@dataclass(frozen=True, slots=True)
class AngleCalibration:
    """Pendulum angle encoder ↔ θ.

    Attributes:
        counts_per_rev: encoder counts per revolution, 2..65536 (the ENCODER.ANGLE field
            is 16-bit, and the sensor node reduces the count modulo this).
        sign: +1 if the count increases as the pole leans towards −x (the paper's
            positive θ), −1 otherwise.
        zero_counts: the count read with the pole upright, in the 16-bit field range.
    """

    counts_per_rev: int
    sign: int = 1
    zero_counts: int = 0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        _require_int(owner, "counts_per_rev", self.counts_per_rev, 2, ANGLE_COUNTS_PER_REV_MAX)
        _require_sign(owner, self.sign)
        _require_int(owner, "zero_counts", self.zero_counts, ANGLE_COUNTS_MIN, ANGLE_COUNTS_MAX)

    @property
    def rad_per_count(self) -> float:
        """Resolution in rad per count."""
        return _TWO_PI / self.counts_per_rev

    def to_rad(self, counts: int) -> float:
        """Convert an encoder count to θ in rad, wrapped to (−π, π].

        The wrap is done on integers first, so it is exact and any count (also one the
        sensor node did not reduce) maps to the same pose.
        """
        cpr = self.counts_per_rev
        steps = (self.sign * (counts - self.zero_counts)) % cpr
        if 2 * steps > cpr:
            steps -= cpr
        elif 2 * steps == cpr:
            # half a turn: steps·2π/cpr can round to just above π; the wrap is (−π, π]
            return math.pi
        return steps * _TWO_PI / cpr

    def to_counts(self, theta_rad: float) -> int:
        """Convert θ in rad to the count the sensor node sends.

        Returns:
            The nearest count (ties to even), reduced modulo ``counts_per_rev`` into
            ``-(cpr // 2) .. cpr - cpr // 2 - 1`` as ENCODER.ANGLE carries it.

        Raises:
            ValueError: if ``theta_rad`` is not finite.
        """
        _require_finite(type(self).__name__, "angle", theta_rad)
        cpr = self.counts_per_rev
        steps = round(theta_rad * cpr / _TWO_PI)
        half = cpr // 2
        return (self.zero_counts + self.sign * steps + half) % cpr - half


@dataclass(frozen=True, slots=True)
class CartCalibration:
    """Cart position encoder ↔ x_c.

    Attributes:
        counts_per_metre: encoder counts per metre of travel (1e6 for 1 µm per count),
            finite and > 0.
        sign: +1 if the count increases as the cart moves towards +x, −1 otherwise.
        zero_counts: the count read with the cart at the track centre, in the 24-bit
            field range.
    """

    counts_per_metre: float
    sign: int = 1
    zero_counts: int = 0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        _require_positive_finite(owner, "counts_per_metre", self.counts_per_metre)
        _require_sign(owner, self.sign)
        _require_int(owner, "zero_counts", self.zero_counts, CART_COUNTS_MIN, CART_COUNTS_MAX)

    def to_m(self, counts: int) -> float:
        """Convert an encoder count to x_c in m."""
        return self.sign * (counts - self.zero_counts) / self.counts_per_metre

    def to_counts(self, x_m: float) -> int:
        """Convert x_c in m to the nearest encoder count (ties to even).

        The result is not clamped to the 24-bit field; the codec clamps and flags it.

        Raises:
            ValueError: if ``x_m`` is not finite.
        """
        _require_finite(type(self).__name__, "position", x_m)
        return self.zero_counts + self.sign * round(x_m * self.counts_per_metre)


@dataclass(frozen=True, slots=True)
class DriveCalibration:
    """Force on the cart ↔ motor current.

    Attributes:
        force_constant_N_per_A: K_f in N/A, finite and > 0.
        sign: +1 if positive current pushes the cart towards +x, −1 otherwise.
    """

    force_constant_N_per_A: float
    sign: int = 1

    def __post_init__(self) -> None:
        owner = type(self).__name__
        _require_positive_finite(owner, "force_constant_N_per_A", self.force_constant_N_per_A)
        _require_sign(owner, self.sign)

    def current_for_force(self, force_N: float) -> float:
        """Current in A that produces ``force_N`` (N); NaN stays NaN."""
        return self.sign * force_N / self.force_constant_N_per_A

    def force_for_current(self, current_A: float) -> float:
        """Force in N produced by ``current_A`` (A)."""
        return self.sign * current_A * self.force_constant_N_per_A

    def force_to_mA(self, force_N: float) -> tuple[int, bool]:
        """Wire current in mA for ``force_N``, saturated; never raises.

        Returns:
            ``(mA, clamped)``; see :func:`amps_to_mA`.
        """
        return amps_to_mA(self.current_for_force(force_N))

    def mA_to_force(self, current_mA: int) -> float:
        """Force in N for a wire current in mA."""
        return self.force_for_current(mA_to_amps(current_mA))


_SECTIONS: dict[str, type[AngleCalibration] | type[CartCalibration] | type[DriveCalibration]] = {
    "angle": AngleCalibration,
    "cart": CartCalibration,
    "drive": DriveCalibration,
}


@dataclass(frozen=True, slots=True)
class RigCalibration:
    """Everything needed to turn rig frames into the paper's state and force into current."""

    angle: AngleCalibration
    cart: CartCalibration
    drive: DriveCalibration

    def measurement(self, angle_counts: int, cart_counts: int) -> tuple[float, float]:
        """Return ``(θ in rad, x_c in m)`` for the counts of one ENCODER frame."""
        return self.angle.to_rad(angle_counts), self.cart.to_m(cart_counts)

    @classmethod
    def from_mapping(cls, config: Mapping[str, Any]) -> RigCalibration:
        """Build from a config mapping such as a parsed ``[calibration]`` TOML table.

        Args:
            config: ``{"angle": {...}, "cart": {...}, "drive": {...}}`` whose inner keys
                are the field names of the three calibration classes.

        Returns:
            The validated calibration.

        Raises:
            ValueError: naming the section and key, for a missing or unknown section or
                key, or a value outside what the field allows.
        """
        missing = [name for name in _SECTIONS if name not in config]
        unknown = [name for name in config if name not in _SECTIONS]
        if missing or unknown:
            raise ValueError(
                f"calibration: sections must be exactly {list(_SECTIONS)}; "
                f"missing {missing}, unknown {unknown}"
            )
        built: dict[str, Any] = {}
        for name, section_cls in _SECTIONS.items():
            section = config[name]
            if not isinstance(section, Mapping):
                raise ValueError(
                    f"calibration.{name} must be a table of keys, got {type(section).__name__}"
                )
            allowed = [f.name for f in fields(section_cls)]
            extra = [key for key in section if key not in allowed]
            if extra:
                raise ValueError(
                    f"calibration.{name}: unknown key(s) {extra}; allowed keys are {allowed}"
                )
            try:
                built[name] = section_cls(**section)
            except TypeError as exc:  # a required key is missing
                raise ValueError(f"calibration.{name}: {exc}; allowed keys are {allowed}") from None
            except ValueError as exc:
                raise ValueError(f"calibration.{name}: {exc}") from None
        return cls(**built)
