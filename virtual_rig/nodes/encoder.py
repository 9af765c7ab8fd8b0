"""The encoder (sensor) node: samples the plant on SYNC and answers with ENCODER.

Sensor model (``[sensors]`` of the profile), per SYNC:

* the sample is the plant's true (θ, x_c) at the SYNC's rig time (lockstep: t_k);
* optional white noise, ``angle_noise_std_counts`` and ``position_noise_std_counts``
  (1σ, counts), from the node's own seeded ``random.Random``;
* counts = ``sign · value · resolution + offset``, rounded to the nearest count (ties to
  even) and, for the angle, reduced modulo ``counts_per_rev`` into
  ``-(cpr // 2) .. cpr - cpr // 2 - 1`` as the DBC's ENCODER.ANGLE says. The conversion
  *is* the drivers' :class:`~drivers.calibration.AngleCalibration` /
  :class:`~drivers.calibration.CartCalibration` ``to_counts`` with the profile's signs
  and offsets, so the host's calibration built from the same numbers inverts it exactly
  (within half a count).

The wire carries whole counts, so the node rounds even when the profile says
``quantise = false`` (the paper profile): the bus itself then adds at most half a count
(0.31 mrad, 0.5 µm at the bundled resolutions). A non-finite plant state (a diverged
simulation) is sent as 0 counts with ANGLE_ERROR / CART_ERROR set, as is a cart count
beyond the 24-bit field (CART_ERROR).

The reply goes out ``reply_latency`` after the SYNC in real time; in lockstep it is sent
at once (no wall time passes inside a period; the sample time is t_k either way).
"""

from __future__ import annotations

import random
from collections.abc import Callable

import can

from drivers.calibration import (
    AngleCalibration,
    CartCalibration,
    DriveCalibration,
    RigCalibration,
)
from drivers.codec import SyncFrame, encode_encoder
from drivers.e2e import AliveCounter
from drivers.frames import FrameReceiver, make_message
from drivers.protocol import CART_COUNTS_MAX, CART_COUNTS_MIN, ENCODER_ID, EncoderStatus
from virtual_rig.nodes.base import Node, NodeLink
from virtual_rig.profiles.schema import RigProfile, SensorParams

Sampler = Callable[[], tuple[float, float]]
"""``sample() -> (θ rad, x_c m)``: the plant's true pose now."""

_ANGLE_ERROR = int(EncoderStatus.ANGLE_ERROR)
_CART_ERROR = int(EncoderStatus.CART_ERROR)


def angle_calibration(sensors: SensorParams) -> AngleCalibration:
    """The angle calibration the profile's pendulum encoder implies.

    The offset is reduced modulo ``counts_per_rev`` first (the same pose), so any
    integer offset a profile holds fits the 16-bit field.

    Raises:
        ValueError: if ``counts_per_rev`` exceeds what ENCODER.ANGLE can carry (65536).
    """
    cpr = sensors.counts_per_rev
    half = cpr // 2
    zero = (sensors.angle_offset_counts + half) % cpr - half
    return AngleCalibration(counts_per_rev=cpr, sign=sensors.angle_sign, zero_counts=zero)


def cart_calibration(sensors: SensorParams) -> CartCalibration:
    """The cart calibration the profile's linear encoder implies.

    Raises:
        ValueError: if ``position_offset_counts`` is outside the 24-bit field.
    """
    return CartCalibration(
        counts_per_metre=sensors.counts_per_m,
        sign=sensors.position_sign,
        zero_counts=sensors.position_offset_counts,
    )


def profile_calibration(profile: RigProfile) -> RigCalibration:
    """The host calibration that inverts this profile's sensors and drive.

    For tests and the ``hil sim`` default; a host for a real rig writes its own.
    The drive's current sign is +1 (positive current pushes the cart towards +x).
    """
    return RigCalibration(
        angle=angle_calibration(profile.sensors),
        cart=cart_calibration(profile.sensors),
        drive=DriveCalibration(force_constant_N_per_A=profile.actuator.K_f, sign=1),
    )


class EncoderNode(Node):
    """Answers every SYNC with an ENCODER frame sampled from the plant.

    Args:
        sensors: the profile's sensor model.
        sample: returns the plant's true (θ, x_c) at the present rig time.
        seed: seed of the noise generator (only drawn from when noise is on).

    Attributes:
        status: :class:`~drivers.protocol.EncoderStatus` bits sent in every frame on
            top of the ones the node sets itself (e.g. ``CART_NOT_REFERENCED``).
        health: receive counts of the SYNC frames this node judged.
        samples: number of ENCODER frames produced.
    """

    name = "encoder"
    listens = ("SYNC",)

    def __init__(self, sensors: SensorParams, sample: Sampler, *, seed: int = 0) -> None:
        super().__init__()
        try:
            self.angle_cal = angle_calibration(sensors)
            self.cart_cal = cart_calibration(sensors)
        except ValueError as exc:
            raise ValueError(f"[sensors] cannot be put on the ENCODER frame: {exc}") from None
        self._sample = sample
        self._rng = random.Random(seed)
        self._angle_noise = sensors.angle_noise_std_counts * self.angle_cal.rad_per_count
        self._cart_noise = sensors.position_noise_std_counts / sensors.counts_per_m
        self.latency = sensors.reply_latency
        self.status = 0
        self._rx = FrameReceiver(["SYNC"])
        self.health = self._rx.health
        self._angle_counts = self.angle_cal.to_counts
        self._cart_counts = self.cart_cal.to_counts
        self._counter = AliveCounter()
        self._send: Callable[[can.Message, float | None], None] | None = None
        self.samples = 0

    def attach(self, link: NodeLink) -> None:
        """Connect to the rig (caches the send path: this runs 1000 times a second)."""
        super().attach(link)
        self._send = link.send

    def counts(self, theta: float, x: float) -> tuple[int, int, int]:
        """Sensor model for one true pose: ``(status bits, angle counts, cart counts)``.

        Noise, if configured, is drawn here.
        """
        status = self.status
        if self._angle_noise:
            theta += self._rng.gauss(0.0, self._angle_noise)
        if self._cart_noise:
            x += self._rng.gauss(0.0, self._cart_noise)
        try:
            angle = self._angle_counts(theta)
        except (ValueError, OverflowError):  # non-finite, or too large for any count
            angle = 0
            status |= _ANGLE_ERROR
        try:
            cart = self._cart_counts(x)
        except (ValueError, OverflowError):
            cart = 0
            status |= _CART_ERROR
        if not CART_COUNTS_MIN <= cart <= CART_COUNTS_MAX:
            status |= _CART_ERROR
        return status, angle, cart

    def on_frame(self, msg: can.Message, t: float) -> None:
        """Sample on a valid SYNC and send ENCODER carrying its cycle."""
        frame = self._rx.receive(msg)  # judged like every frame (type, id, length)
        if not isinstance(frame, SyncFrame):
            return
        theta, x = self._sample()
        status, angle, cart = self.counts(theta, x)
        payload, _ = encode_encoder(self._counter.next(), status, frame.cycle, angle, cart)
        reply = make_message(ENCODER_ID, payload)
        self.samples += 1
        send = self._send
        assert send is not None, "encoder node not attached to a rig"
        send(reply, t + self.latency if self.latency else None)

