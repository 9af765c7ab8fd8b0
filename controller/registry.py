"""Controllers by configuration name, with Table 1 as each one's named preset."""

from __future__ import annotations

import dataclasses
from typing import Protocol

from controller.base import ControllerBase
from controller.contract import VelocitySource
from controller.hierarchical import DOSHFTSMParams, HFTSMParams, HSMParams
from controller.lqr import LQRParams
from controller.model import CartPoleParams
from controller.observer import TanhGains


class ControllerParams(Protocol):
    """A parameter set that can build its controller, and whose class has the preset."""

    @classmethod
    def table1(cls) -> ControllerParams:
        """The preset: the paper's Table 1 (or the project's defaults where it has none)."""
        ...

    def build(
        self,
        plant: CartPoleParams,
        dt: float,
        velocity: VelocitySource = ...,
        td_gains: TanhGains | None = ...,
    ) -> ControllerBase:
        """Build the controller."""
        ...


#: name -> the parameter class whose ``table1()`` is the preset. The one list of
#: controllers: the config, the command line and the paper study take their names from
#: here, so adding a controller is one entry (and its module). The order is Table 2's
#: (the paper study runs and prints them so), then the LQR reference.
PARAMS: dict[str, type[ControllerParams]] = {
    "hsm": HSMParams,
    "hftsm": HFTSMParams,
    "doshftsm": DOSHFTSMParams,
    "lqr": LQRParams,
}

#: How a law estimates its disturbance (``[controller] observer``): ``tanh`` as the paper
#: gives it (DOSHFTSM: the TANH DOB (5); the laws without a disturbance term: none), ``off``
#: with n̂ held at 0 (the ablation; the same as ``tanh`` for HSM, HFTSM and LQR).
OBSERVERS: tuple[str, ...] = ("tanh", "off")

#: The registry's names in its order (Table 2's, then LQR), derived from :data:`PARAMS`.
NAMES: tuple[str, ...] = tuple(PARAMS)


def names() -> tuple[str, ...]:
    """The names a controller can be chosen by (config ``[controller] name``,
    ``--controller``), in the registry's order: Table 2's, then LQR."""
    return tuple(PARAMS)


def preset(name: str) -> ControllerParams:
    """Table 1 parameters of the controller called ``name`` (case-insensitive).

    Raises:
        ValueError: for an unknown name, listing the known ones.
    """
    try:
        cls = PARAMS[name.lower()]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r}; choose one of {', '.join(names())}"
        ) from None
    return cls.table1()


def make_controller(
    name: str,
    plant: CartPoleParams,
    dt: float,
    velocity: VelocitySource | str = VelocitySource.MEASURED,
    td_gains: TanhGains | None = None,
    params: ControllerParams | None = None,
    observer: str = "tanh",
) -> ControllerBase:
    """Build controller ``name`` with ``params`` (default: its Table 1 preset).

    Args:
        name: one of :data:`NAMES`.
        plant: the nominal plant the law assumes.
        dt: sample period, s.
        velocity: ``"td"`` or ``"measured"`` (or a :class:`VelocitySource`).
        td_gains: tracking-differentiator gains (default: Table 1's observer gains).
        params: a parameter set; its type must match ``name``.
        observer: one of :data:`OBSERVERS`.
    """
    if isinstance(velocity, str):
        try:
            velocity = VelocitySource(velocity.lower())
        except ValueError:
            raise ValueError(
                f"velocity source {velocity!r}; choose one of "
                f"{', '.join(v.value for v in VelocitySource)}"
            ) from None
    if observer not in OBSERVERS:
        raise ValueError(f"observer {observer!r}; choose one of {', '.join(OBSERVERS)}")
    p = params if params is not None else preset(name)
    if observer == "off" and getattr(p, "observer", None) is not None:
        p = dataclasses.replace(p, observer=None)  # type: ignore[type-var]
    return p.build(plant, dt, velocity, td_gains)
