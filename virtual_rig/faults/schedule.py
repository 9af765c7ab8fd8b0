"""Fault schedules: which fault, on which message, when, with which parameters.

A schedule is a list of entries plus a seed. From a TOML file (``--faults FILE.toml``)::

    seed = 7                      # optional, default 0: seeds every random choice

    [[fault]]
    fault = "drop"                # what to do (table below)
    message = "ENCODER"           # DBC message name, for the frame faults
    start_cycle = 100             # or start_s = 0.1 (rig time, s); default start_cycle = 0
    duration = 20                 # in cycles with start_cycle, in s with start_s;
                                  # omitted: until the end of the run
    probability = 0.5             # fault-specific parameters, flat in the entry
    burst = 3

or from code, ``FaultSchedule.from_entries([{"fault": "drop", "message": "ENCODER",
"start_cycle": 100, "duration": 20}], seed=7)``.

An entry is active for cycles ``start_cycle <= k < start_cycle + duration`` (k: the
rig's SYNC count, 0 at the first SYNC) or rig times ``start_s <= t < start_s +
duration``. Frame faults act on frames of ``message`` while active; which side they
act on follows from the DBC's sender: frames the rig transmits (ENCODER, DRIVE_STATUS,
ESTOP_BUTTON, ESTOP_DRIVE) are faulted on their way to the bus, frames the host sends
(SYNC, CURRENT_CMD, ESTOP_HOST) on their way from the bus to the rig's nodes.

======================  ===========================================================
fault                   parameters (default)
======================  ===========================================================
``drop``                ``probability`` (1.0) that a frame starts a drop burst of
                        ``burst`` (1) frames; a burst started inside the window
                        runs to its end after the window has closed
``delay``               ``periods`` (1) or ``seconds``: hold each frame back that long
``duplicate``           ``copies`` (1) extra copies, same bytes (a repeated counter)
``corrupt_crc``         ``xor`` (0xFF) into the CRC byte; E2E-protected messages only
``wrong_dlc``           ``dlc`` (DLC - 1): truncate, or pad with zeros
``bit_flip``            ``bits`` (1) random bits flipped in the payload, after the CRC
``frozen_encoder``      ENCODER only: the last counts before the fault repeat, with
                        fresh counters and CRC; ``stale_flag`` (false) also sets
                        STALE_SAMPLE (an honest sensor); ``freeze`` (``both``):
                        which counts repeat, ``both``, ``angle`` or ``cart`` (the
                        other one stays live)
``babble``              a babbling node: ``id`` (0x001) or ``message`` to flood,
                        ``burst`` (4) frames every ``interval_s`` (0.001) s, ``dlc``
                        (8), ``fill`` (0xAA)
``drive_fault``         ``cause``: a DriveFault name (INTERNAL, OVERCURRENT, ...), its
                        cause present while active, latched until a reset after it
``silence``             the rig sends nothing; ``rx`` (false): it also hears nothing
======================  ===========================================================

Every frame fault also takes ``probability`` (1.0): the chance that a frame is affected
(drawn from the entry's own generator, seeded from the schedule's seed and the entry's
position, so a run is repeatable and entries do not disturb each other's draws).

Errors name the source, the entry (number and what it is), the key, the bad value and
what is allowed.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.protocol import MESSAGES, MESSAGES_BY_NAME, DriveFault

#: Frame faults: they transform frames of one message.
FRAME_FAULTS = (
    "drop",
    "delay",
    "duplicate",
    "corrupt_crc",
    "wrong_dlc",
    "bit_flip",
    "frozen_encoder",
)
#: Control faults: they switch a node's behaviour on and off.
CONTROL_FAULTS = ("babble", "drive_fault", "silence")
FAULT_KINDS = FRAME_FAULTS + CONTROL_FAULTS

#: Tolerance of a time-based entry's bounds, s: a window starting at 0.01 s opens at the
#: SYNC whose rig time is 0.01 - 1 ulp.
_TIME_TOL = 1e-9

_COMMON_KEYS = ("fault", "message", "start_cycle", "start_s", "duration")
_ALL_MESSAGES = tuple(m.name for m in MESSAGES)
_E2E_MESSAGES = tuple(m.name for m in MESSAGES if m.data_id is not None)
_DRIVE_FAULT_NAMES = tuple(f.name for f in DriveFault if f.name is not None)


class ScheduleError(ValueError):
    """A fault schedule holds an entry, key or value that is not allowed."""


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True, slots=True)
class _Param:
    """One parameter: default (None: no default), check, and the rule for errors."""

    default: object
    check: Callable[[object], bool]
    rule: str


def _int_in(lo: int, hi: int) -> Callable[[object], bool]:
    return lambda v: _is_int(v) and lo <= v <= hi  # type: ignore[operator]


def _num_in(lo: float, hi: float, lo_open: bool = False) -> Callable[[object], bool]:
    def check(v: object) -> bool:
        if not _is_number(v):
            return False
        value = float(v)  # type: ignore[arg-type]
        return (lo < value if lo_open else lo <= value) and value <= hi

    return check


def _is_bool(v: object) -> bool:
    return isinstance(v, bool)


_PROBABILITY = _Param(1.0, _num_in(0.0, 1.0), "a number in [0, 1]")

_PARAMS: dict[str, dict[str, _Param]] = {
    "drop": {
        "probability": _PROBABILITY,
        "burst": _Param(1, _int_in(1, 1_000_000), "an integer >= 1 (frames)"),
    },
    "delay": {
        "probability": _PROBABILITY,
        "periods": _Param(None, _int_in(1, 100_000), "an integer >= 1 (control periods)"),
        "seconds": _Param(None, _num_in(0.0, 10.0, lo_open=True), "a number in (0, 10] (s)"),
    },
    "duplicate": {
        "probability": _PROBABILITY,
        "copies": _Param(1, _int_in(1, 16), "an integer in 1..16 (extra copies)"),
    },
    "corrupt_crc": {
        "probability": _PROBABILITY,
        "xor": _Param(0xFF, _int_in(1, 0xFF), "an integer in 1..255 (XOR mask)"),
    },
    "wrong_dlc": {
        "probability": _PROBABILITY,
        "dlc": _Param(None, _int_in(0, 8), "an integer in 0..8, not the message's DLC"),
    },
    "bit_flip": {
        "probability": _PROBABILITY,
        "bits": _Param(1, _int_in(1, 64), "an integer in 1..64 (bits per frame)"),
    },
    "frozen_encoder": {
        "stale_flag": _Param(False, _is_bool, "true or false"),
        "freeze": _Param("both", lambda v: v in ("both", "angle", "cart"),
                         "one of both, angle, cart"),
    },
    "babble": {
        "id": _Param(None, _int_in(0, 0x7FF), "an 11-bit identifier 0..2047"),
        "burst": _Param(4, _int_in(1, 10_000), "an integer >= 1 (frames per burst)"),
        "interval_s": _Param(0.001, _num_in(0.0, 10.0, lo_open=True), "a number in (0, 10] s"),
        "dlc": _Param(8, _int_in(0, 8), "an integer in 0..8"),
        "fill": _Param(0xAA, _int_in(0, 0xFF), "an integer in 0..255"),
    },
    "drive_fault": {
        "cause": _Param(
            None,
            lambda v: v in _DRIVE_FAULT_NAMES,
            "one of " + ", ".join(_DRIVE_FAULT_NAMES),
        ),
    },
    "silence": {
        "rx": _Param(False, _is_bool, "true or false"),
    },
}

#: Messages each fault may name (None: ``message`` is not allowed).
_MESSAGES_FOR: dict[str, tuple[str, ...] | None] = {
    "drop": _ALL_MESSAGES,
    "delay": _ALL_MESSAGES,
    "duplicate": _ALL_MESSAGES,
    "corrupt_crc": _E2E_MESSAGES,
    "wrong_dlc": _ALL_MESSAGES,
    "bit_flip": _ALL_MESSAGES,
    "frozen_encoder": ("ENCODER",),
    "babble": _ALL_MESSAGES,
    "drive_fault": None,
    "silence": None,
}


@dataclass(frozen=True, slots=True)
class FaultEntry:
    """One validated schedule entry.

    Attributes:
        index: position in the schedule, 1-based (as errors and reports name it).
        fault: one of :data:`FAULT_KINDS`.
        message: DBC message name, or None (control faults; babble by ``id``).
        start_cycle: first active cycle, or None if timed by ``start_s``.
        start_s: first active rig time, s, or None if timed by ``start_cycle``.
        duration: active length, cycles or s (``inf``: to the end of the run).
        params: the fault's parameters, defaults filled in.
    """

    index: int
    fault: str
    message: str | None
    start_cycle: int | None
    start_s: float | None
    duration: float
    params: Mapping[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """``fault #3 (drop on ENCODER)``: how errors and reports name the entry."""
        target = f" on {self.message}" if self.message else ""
        return f"fault #{self.index} ({self.fault}{target})"

    @property
    def direction(self) -> str:
        """``"tx"`` for a message the rig sends, ``"rx"`` for one it receives, ``""``
        for a control fault."""
        if self.fault in CONTROL_FAULTS or self.message is None:
            return ""
        return "rx" if MESSAGES_BY_NAME[self.message].sender == "HOST" else "tx"

    def active(self, cycle: int, t: float) -> bool:
        """True at cycle ``cycle`` / rig time ``t`` (s)."""
        if self.start_cycle is not None:
            return self.start_cycle <= cycle < self.start_cycle + self.duration
        assert self.start_s is not None
        return self.start_s - _TIME_TOL <= t < self.start_s + self.duration - _TIME_TOL

    def window(self) -> tuple[float, float, float, float]:
        """``(k_lo, k_hi, t_lo, t_hi)``, the bounds :meth:`active` tests: the entry is
        active exactly when ``k_lo <= cycle < k_hi`` or ``t_lo <= t < t_hi`` (the range
        of the other kind is empty)."""
        if self.start_cycle is not None:
            return self.start_cycle, self.start_cycle + self.duration, math.inf, -math.inf
        assert self.start_s is not None
        t_lo, t_hi = self.start_s - _TIME_TOL, self.start_s + self.duration - _TIME_TOL
        return math.inf, -math.inf, t_lo, t_hi

    def bounds_s(self) -> tuple[float, float] | None:
        """``(start, end)`` rig times of a time-based entry, else None."""
        if self.start_s is None:
            return None
        return self.start_s, self.start_s + self.duration


@dataclass(frozen=True, slots=True)
class FaultSchedule:
    """A validated list of fault entries and the seed of their random draws.

    Attributes:
        entries: in file order.
        seed: seeds every entry's generator (with the entry's index).
        source: where it came from, for messages.
    """

    entries: tuple[FaultEntry, ...] = ()
    seed: int = 0
    source: str = "<code>"

    @classmethod
    def from_entries(
        cls, entries: Iterable[Mapping[str, Any]], *, seed: int = 0, source: str = "<code>"
    ) -> FaultSchedule:
        """Validate entries given as mappings (see the module docstring).

        Raises:
            ScheduleError: naming the entry, key, value and what is allowed.
        """
        if not _is_int(seed):
            raise ScheduleError(f"{source}: seed = {seed!r}: must be an integer")
        parsed = tuple(
            _parse_entry(raw, i, source) for i, raw in enumerate(list(entries), start=1)
        )
        return cls(parsed, seed, source)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<code>") -> FaultSchedule:
        """Validate a parsed TOML document ``{"seed": int, "fault": [{...}, ...]}``.

        Raises:
            ScheduleError: for an unknown top-level key or any bad entry.
        """
        for key in data:
            if key not in ("seed", "fault"):
                raise ScheduleError(
                    f"{source}: unknown top-level key {key!r}; allowed keys are seed, "
                    "fault (write each entry as a [[fault]] table)"
                )
        faults = data.get("fault", [])
        if not isinstance(faults, list) or not all(isinstance(f, dict) for f in faults):
            raise ScheduleError(
                f"{source}: fault = {faults!r}: must be an array of tables ([[fault]])"
            )
        return cls.from_entries(faults, seed=data.get("seed", 0), source=source)

    def __len__(self) -> int:
        return len(self.entries)


def load_schedule(path: str | os.PathLike[str]) -> FaultSchedule:
    """Load and validate a fault schedule TOML file.

    Raises:
        ScheduleError: the file cannot be read or parsed, or an entry is not allowed.
    """
    source = os.fspath(path)
    try:
        raw = Path(source).read_bytes()
    except OSError as exc:
        raise ScheduleError(f"{source}: cannot read fault schedule: {exc.strerror}") from exc
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScheduleError(f"{source}: not a valid TOML file: {exc}") from exc
    return FaultSchedule.from_mapping(data, source)


def _parse_entry(raw: Mapping[str, Any], index: int, source: str) -> FaultEntry:
    where = f"{source}: fault #{index}"
    if not isinstance(raw, Mapping):
        raise ScheduleError(f"{where}: must be a table of keys, got {raw!r}")

    def fail(key: str, value: object, allowed: str) -> ScheduleError:
        return ScheduleError(f"{where}: key {key!r} = {value!r}: allowed {allowed}")

    fault = raw.get("fault")
    if fault not in FAULT_KINDS:
        if "fault" not in raw:
            raise ScheduleError(f"{where}: key 'fault' is missing; allowed values are " +
                                ", ".join(FAULT_KINDS))  # fmt: skip
        raise fail("fault", fault, "values are " + ", ".join(FAULT_KINDS))
    assert isinstance(fault, str)
    allowed_messages = _MESSAGES_FOR[fault]
    message = raw.get("message")
    if message is not None or "message" in raw:
        if allowed_messages is None:
            raise fail("message", message, f"none: {fault} acts on the whole rig, not a message")
        if message not in allowed_messages:
            raise fail("message", message, "values are " + ", ".join(allowed_messages))
    elif fault == "frozen_encoder":
        message = "ENCODER"
    elif fault in FRAME_FAULTS:
        raise ScheduleError(
            f"{where} ({fault}): key 'message' is missing; allowed values are "
            + ", ".join(allowed_messages or ())
        )
    label = f"{where} ({fault}{' on ' + message if message else ''})"

    def bad(key: str, value: object, allowed: str) -> ScheduleError:
        return ScheduleError(f"{label}: key {key!r} = {value!r}: allowed {allowed}")

    specs = _PARAMS[fault]
    allowed_keys = _COMMON_KEYS + tuple(specs)
    for key in raw:
        if key not in allowed_keys:
            raise ScheduleError(
                f"{label}: unknown key {key!r} = {raw[key]!r}; allowed keys are "
                + ", ".join(allowed_keys)
            )
    start_cycle: int | None = None
    start_s: float | None = None
    if "start_cycle" in raw and "start_s" in raw:
        raise bad("start_s", raw["start_s"], "only one of start_cycle and start_s")
    if "start_s" in raw:
        value = raw["start_s"]
        if not (_is_number(value) and value >= 0):
            raise bad("start_s", value, "a finite number >= 0 (s of rig time)")
        start_s = float(value)
    else:
        value = raw.get("start_cycle", 0)
        if not (_is_int(value) and value >= 0):
            raise bad("start_cycle", value, "an integer >= 0 (the rig's SYNC count)")
        start_cycle = value
    duration = math.inf
    if "duration" in raw:
        value = raw["duration"]
        if start_cycle is not None:
            if not (_is_int(value) and value >= 0):
                raise bad("duration", value, "an integer >= 0 (cycles, as start_cycle is)")
        elif not (_is_number(value) and value >= 0):
            raise bad("duration", value, "a finite number >= 0 (s, as start_s is)")
        duration = float(value)
    params: dict[str, Any] = {}
    for key, spec in specs.items():
        if key in raw:
            value = raw[key]
            if not spec.check(value):
                raise bad(key, value, spec.rule)
            params[key] = value
        elif spec.default is not None:
            params[key] = spec.default
    if fault == "delay":
        if "periods" in params and "seconds" in params:
            raise bad("seconds", params["seconds"], "only one of periods and seconds")
        if "seconds" not in params:
            params.setdefault("periods", 1)
    elif fault == "wrong_dlc":
        assert message is not None
        dlc = MESSAGES_BY_NAME[message].dlc
        params.setdefault("dlc", dlc - 1 if dlc > 0 else 1)
        if params["dlc"] == dlc:
            raise bad("dlc", params["dlc"], f"an integer in 0..8 other than {message}'s DLC {dlc}")
    elif fault == "babble":
        if message is not None and "id" in raw:
            raise bad("id", raw["id"], "only one of id and message")
        if "id" not in params:
            params["id"] = MESSAGES_BY_NAME[message].frame_id if message else 0x001
    elif fault == "drive_fault" and "cause" not in params:
        raise ScheduleError(
            f"{label}: key 'cause' is missing; allowed values are " + ", ".join(_DRIVE_FAULT_NAMES)
        )
    return FaultEntry(index, fault, message, start_cycle, start_s, duration, params)
