"""Worst-case bus load of the rig schedule on classic CAN.

A classic base frame (11-bit identifier) with ``n`` data bytes has 44 + 8n bits from
start-of-frame to end-of-frame, 3 bits of interframe space, and at most
``floor((34 + 8n - 1) / 4)`` stuff bits in the 34 + 8n bits that are stuffed (SOF to
the CRC): 47 + 8n + floor((33 + 8n) / 4) bits in the worst case (Davis et al., 2007).

The rig schedule at 1 kHz and 1 Mbit/s (``DEFAULT_SCHEDULE``): SYNC (DLC 1) 65 bits,
ENCODER (DLC 8) 135 bits and CURRENT_CMD (DLC 8) 135 bits every period, DRIVE_STATUS
(DLC 5) 105 bits every 10th period (100 Hz): 345.5 bits per period, a **bus load of
34.55 %**, within the 40 % budget. (The 47 already holds the 3 interframe bits; adding
them once more, as a stricter reading of the formula does, gives 35.48 %.) DRIVE_STATUS
at 1 kHz would take the schedule to 44.0 %, beyond the budget, which is why it runs at
100 Hz. CURRENT_CMD is 8 bytes with or without authentication (its AUTH_TAG is 0 when
authentication is off): one layout for both, 40 bits a period more than the 4-byte
command it replaced. E-stop frames (85 bits; ESTOP_HOST 125) are events and not part of
the figure, nor is DRIVE_SESSION (115 bits), which the drive sends only with
authentication on and only while it makes no force.
``tests/drivers/test_drivers_busload.py`` recomputes these numbers from the DBC.
"""

from __future__ import annotations

from collections.abc import Iterable

from drivers.protocol import CONTROL_PERIOD_S, MESSAGES

#: Bus-load budget of the rig schedule (fraction of the bit rate).
BUS_LOAD_BUDGET = 0.40


def frame_bits(dlc: int) -> int:
    """Worst-case length of a classic base frame on the wire, interframe space included.

    Args:
        dlc: data bytes, 0..8.

    Returns:
        ``47 + 8*dlc + floor((34 + 8*dlc - 1) / 4)`` bits.

    Raises:
        ValueError: if ``dlc`` is outside 0..8.
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN dlc must be in 0..8, got {dlc!r}")
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def bus_load(rate_hz: float, bitrate: float, messages: Iterable[tuple[int, float]]) -> float:
    """Fraction of the bus a periodic schedule occupies, worst-case stuffing.

    Args:
        rate_hz: control-loop rate in Hz.
        bitrate: bus bit rate in bit/s.
        messages: ``(dlc, frames_per_period)`` pairs; e.g. ``(5, 0.1)`` for a DLC-5
            frame sent every tenth period.

    Returns:
        Load as a fraction (0.3148 for 31.48 %).

    Raises:
        ValueError: if a rate is not positive, or a dlc or count is out of range.
    """
    if not rate_hz > 0 or not bitrate > 0:
        raise ValueError(f"rate_hz and bitrate must be positive, got {rate_hz!r}, {bitrate!r}")
    bits_per_period = 0.0
    for dlc, per_period in messages:
        if not per_period >= 0:
            raise ValueError(f"frames_per_period must be >= 0, got {per_period!r}")
        bits_per_period += frame_bits(dlc) * per_period
    return bits_per_period * rate_hz / bitrate


#: The periodic rig schedule as ``(dlc, frames_per_period)``, from the message cycle times.
DEFAULT_SCHEDULE: tuple[tuple[int, float], ...] = tuple(
    (m.dlc, CONTROL_PERIOD_S / m.cycle_time_s) for m in MESSAGES if m.cycle_time_s is not None
)
