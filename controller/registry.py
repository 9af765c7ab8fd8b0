"""Controllers by configuration name, with Table 1 as each one's named preset."""

from __future__ import annotations

from typing import Protocol

from controller.base import ControllerBase
from controller.contract import VelocitySource
from controller.hierarchical import DOSHFTSMParams, HFTSMParams, HSMParams
from controller.lqr import LQRParams
from controller.model import CartPoleParams
from controller.observer import TanhGains


class ControllerParams(Protocol):
    """A parameter set that can build its controller."""

    def build(
        self,
        plant: CartPoleParams,
        dt: float,
        velocity: VelocitySource = ...,
        td_gains: TanhGains | None = ...,
    ) -> ControllerBase:
        """Build the controller."""
        ...


#: name -> the parameter class whose ``table1()`` is the preset.
PARAMS: dict[str, type[HSMParams] | type[HFTSMParams] | type[DOSHFTSMParams] | type[LQRParams]] = {
    "doshftsm": DOSHFTSMParams,
    "hsm": HSMParams,
    "hftsm": HFTSMParams,
    "lqr": LQRParams,
}

#: The paper's three controllers, in Table 2's order, then the LQR reference.
NAMES: tuple[str, ...] = ("hsm", "hftsm", "doshftsm", "lqr")


def preset(name: str) -> ControllerParams:
    """Table 1 parameters of the controller called ``name`` (case-insensitive).

    Raises:
        ValueError: for an unknown name, listing the known ones.
    """
    try:
        cls = PARAMS[name.lower()]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r}; choose one of {', '.join(NAMES)}"
        ) from None
    return cls.table1()


def make_controller(
    name: str,
    plant: CartPoleParams,
    dt: float,
    velocity: VelocitySource | str = VelocitySource.MEASURED,
    td_gains: TanhGains | None = None,
    params: ControllerParams | None = None,
) -> ControllerBase:
    """Build controller ``name`` with ``params`` (default: its Table 1 preset).

    Args:
        name: one of :data:`NAMES`.
        plant: the nominal plant the law assumes.
        dt: sample period, s.
        velocity: ``"td"`` or ``"measured"`` (or a :class:`VelocitySource`).
        td_gains: tracking-differentiator gains (default: Table 1's observer gains).
        params: a parameter set; its type must match ``name``.
    """
    if isinstance(velocity, str):
        try:
            velocity = VelocitySource(velocity.lower())
        except ValueError:
            raise ValueError(
                f"velocity source {velocity!r}; choose one of "
                f"{', '.join(v.value for v in VelocitySource)}"
            ) from None
    p = params if params is not None else preset(name)
    return p.build(plant, dt, velocity, td_gains)
