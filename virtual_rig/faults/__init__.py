"""Fault injection: schedules (``schedule.py``) and the filter stage that applies them."""

from virtual_rig.faults.schedule import (
    CONTROL_FAULTS,
    FAULT_KINDS,
    FRAME_FAULTS,
    FaultEntry,
    FaultSchedule,
    ScheduleError,
    load_schedule,
)
from virtual_rig.faults.stage import FaultControls, FaultStage

__all__ = [
    "CONTROL_FAULTS",
    "FAULT_KINDS",
    "FRAME_FAULTS",
    "FaultControls",
    "FaultEntry",
    "FaultSchedule",
    "FaultStage",
    "ScheduleError",
    "load_schedule",
]
