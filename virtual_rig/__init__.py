"""The emulated rig as a CAN bus peer (physics written independently of ``controller``).

Physics layer (this package's core): ``CartPolePlant`` integrates the rig described
by a ``RigProfile`` (``load_profile("paper")`` or ``load_profile("rig")``) and
reports its truth as ``RigState``; ``PaperScenario`` holds the paper's disturbances.
"""

from virtual_rig.disturbance import PaperScenario
from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import ProfileError, RigProfile, load_profile
from virtual_rig.state import RigState

__all__ = [
    "CartPolePlant",
    "PaperScenario",
    "ProfileError",
    "RigProfile",
    "RigState",
    "load_profile",
]
