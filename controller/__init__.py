"""The paper's control math as discrete-time objects (no I/O, no clocks).

See ``controller.model`` for the nominal plant (34). Controllers, observers and the
offline simulator live in their own modules.
"""

from controller.model import CartPoleParams, NominalModel

__all__ = ["CartPoleParams", "NominalModel"]
