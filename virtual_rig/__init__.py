"""The emulated rig as a CAN bus peer (physics written independently of ``controller``).

Physics layer: ``CartPolePlant`` integrates the rig described by a ``RigProfile``
(``load_profile("paper")`` or ``load_profile("rig")``) and reports its truth as
``RigState``; ``PaperScenario`` holds the paper's disturbances.

Bus layer: ``VirtualRig`` puts the encoder, drive, e-stop button and babbling nodes
(``virtual_rig.nodes``) on one python-can bus around the plant, with a fault stage
driven by a ``FaultSchedule`` (``virtual_rig.faults``), in lockstep (``service()``
after each host send) or real time (``start()``/``stop()``); ``python -m virtual_rig``
(``virtual_rig.runner``) runs it as its own process with an MCAP truth log.
``HostProbe`` / ``LockstepSession`` (``virtual_rig.probe``) are a minimal host side for
tests and benchmarks.
"""

from virtual_rig.disturbance import PaperScenario
from virtual_rig.faults import FaultSchedule, ScheduleError, load_schedule
from virtual_rig.plant import CartPolePlant
from virtual_rig.probe import HostProbe, LockstepSession
from virtual_rig.profiles import NodeParams, ProfileError, RigProfile, load_profile
from virtual_rig.rig import TruthRecorder, VirtualRig
from virtual_rig.state import RigState

__all__ = [
    "CartPolePlant",
    "FaultSchedule",
    "HostProbe",
    "LockstepSession",
    "NodeParams",
    "PaperScenario",
    "ProfileError",
    "RigProfile",
    "RigState",
    "ScheduleError",
    "TruthRecorder",
    "VirtualRig",
    "load_profile",
    "load_schedule",
]
