"""Shared machinery of all controllers: velocity source, reset/update bookkeeping, and
the continuous-time realisation used by the offline simulator's ``continuous`` mode.

A controller's internal state z (TD states, integrals, observer states) has two
realisations of the same equations:

* discrete (``reset``/``update``), what the real loop and the ``sampled`` simulation run;
* continuous (``ct_init``/``ct_eval``), which returns the command and ż for a plant state
  x and controller state z, so that an RK4 integrator can evaluate the control inside
  every stage, as a Simulink continuous model would.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

from controller.checks import finite_positive
from controller.contract import Command, Measurement, VelocitySource
from controller.eso import ESOGains, ExtendedStateObserver
from controller.model import CartPoleParams, NominalModel
from controller.observer import TanhGains, TanhTD, tracking_gains


class ControllerBase(ABC):
    """Base class implementing the :class:`controller.contract.Controller` contract.

    Subclasses implement the law (``_reset_law``, ``_step``) and its continuous
    realisation (``_ct_law_init``, ``_ct_law_eval``); this class supplies the rates.

    Args:
        plant: nominal plant parameters (the model the law assumes).
        dt: sample period, s.
        velocity: where θ̇ and ẋ_c come from.
        td_gains: gains of the two tracking differentiators (used with ``VelocitySource.TD``;
            default: :func:`controller.observer.tracking_gains` of dt).
        eso_gains: bandwidth of the two extended state observers (used with
            ``VelocitySource.ESO``, which also supplies a law's disturbance estimate).
    """

    name: str = "controller"

    def __init__(
        self,
        plant: CartPoleParams,
        dt: float,
        velocity: VelocitySource = VelocitySource.MEASURED,
        td_gains: TanhGains | None = None,
        eso_gains: ESOGains | None = None,
    ) -> None:
        dt = finite_positive(f"{self.name}.dt", dt, unit="s")
        if not isinstance(velocity, VelocitySource):
            raise ValueError(
                f"{self.name}: velocity = {velocity!r}; choose one of "
                f"{[v.value for v in VelocitySource]}"
            )
        self.plant = plant
        self.model = NominalModel(plant)
        self.dt = float(dt)
        self.velocity = velocity
        self.td_gains = td_gains if td_gains is not None else tracking_gains(self.dt)
        self._use_td = velocity is VelocitySource.TD
        self._td1 = TanhTD(self.td_gains, self.dt)
        self._td3 = TanhTD(self.td_gains, self.dt)
        self.eso_gains = eso_gains if eso_gains is not None else ESOGains()
        self._eso: ExtendedStateObserver | None = None
        if velocity is VelocitySource.ESO:
            self._eso = ExtendedStateObserver(self.eso_gains, self.dt, self.model)
        #: the ESOs' disturbance estimates in the continuous realisation (ct_eval)
        self._ct_n = (0.0, 0.0)
        self._fresh = True

    # -- discrete-time contract -------------------------------------------------------
    def reset(self, m: Measurement) -> None:
        """Initialise all state from m; the next ``update`` is for the same sample.

        Rates that the caller does not provide (NaN) start at 0.
        """
        x2 = m.x2 if math.isfinite(m.x2) else 0.0
        x4 = m.x4 if math.isfinite(m.x4) else 0.0
        self._td1.reset(m.x1, x2)
        self._td3.reset(m.x3, x4)
        if self._eso is not None:
            self._eso.reset(m.x1, x2, m.x3, x4)
        self._fresh = True
        self._reset_law(m.x1, x2, m.x3, x4)

    def update(self, m: Measurement, periods: int = 1) -> Command:
        """Advance one sample (none on the first call after ``reset``); return the command.

        ``periods``: how many sample periods lie between this sample and the last one
        (more than 1 when the caller missed periods or refused samples). The estimators
        then predict over the periods without a sample (the TDs and the ESOs with their
        rates and the force applied, the DOB with its model, the integrals with this
        sample) before they take this one, instead of reading a gap's motion as one
        period's.

        Raises:
            ValueError: with ``VelocitySource.MEASURED`` when m carries no rates.
        """
        propagate = not self._fresh
        self._fresh = False
        if propagate and periods > 1:
            self._coast(periods - 1)
        if self._use_td:
            if propagate:
                x2 = self._td1.rate(m.x1)
                x4 = self._td3.rate(m.x3)
            else:
                x2 = self._td1.x2
                x4 = self._td3.x2
        elif self._eso is not None:
            eso = self._eso
            if propagate:
                eso.update(m.x1, m.x3)
            cmd = self._step(m.x1, eso.x2, m.x3, eso.x4, propagate)
            eso.set_applied(cmd.u)  # until the caller reports the force it applied
            return cmd
        else:
            x2 = m.x2
            x4 = m.x4
            if x2 != x2 or x4 != x4:  # NaN: the caller gave no rates
                raise ValueError(
                    f"{self.name}: velocity source 'measured' needs Measurement.x2 and .x4;"
                    " pass them, or configure velocity source 'td'"
                )
        return self._step(m.x1, x2, m.x3, x4, propagate)

    def _coast(self, n: int) -> None:
        """Predict the estimators over n periods without a sample (see ``update``)."""
        h = n * self.dt
        if self._use_td:
            for td in (self._td1, self._td3):  # rate held: the TD has no model
                td.x1 += h * td.x2
        elif self._eso is not None:
            self._eso.predict(n)
        self._coast_law(n)

    def _coast_law(self, n: int) -> None:
        """The law's own prediction over n periods without a sample (default: none)."""
        return None

    def report_applied(self, u: float) -> None:
        """Report the force actually applied from this sample on (N): the ESOs (if any)
        predict with it; subclasses with observers of their own extend this."""
        if self._eso is not None:
            self._eso.set_applied(u)

    # -- continuous-time realisation ----------------------------------------------------
    def ct_init(self, x: Sequence[float]) -> list[float]:
        """Controller state z at plant state x (as ``reset`` with the positions of x).

        With a TD velocity source the TDs start at the positions with zero rate, exactly
        as the discrete ``reset`` without measured rates.
        """
        z: list[float] = [x[0], 0.0, x[2], 0.0] if self._use_td else []
        if self._eso is not None:
            z = self._eso.ct_init(x[0], x[2])
        return z + self._ct_law_init(x)

    def ct_eval(self, x: Sequence[float], z: Sequence[float]) -> tuple[Command, list[float]]:
        """Command and ż for plant state x = [x1, x2, x3, x4] and controller state z."""
        x1 = x[0]
        x3 = x[2]
        if self._use_td:
            acc = self._td1.accel
            x2 = z[1]
            x4 = z[3]
            dz = [z[1], acc(z[0] - x1, z[1]), z[3], acc(z[2] - x3, z[3])]
            cmd, dlaw = self._ct_law_eval(x1, x2, x3, x4, z[4:])
            return cmd, dz + dlaw
        eso = self._eso
        if eso is not None:
            x2, x4, n1, n2 = eso.ct_estimates(z, x1)
            self._ct_n = (n1, n2)
            cmd, dlaw = self._ct_law_eval(x1, x2, x3, x4, z[8:])
            return cmd, eso.ct_rhs(z, x1, x3, cmd.u) + dlaw
        cmd, dlaw = self._ct_law_eval(x1, x[1], x3, x[3], z)
        return cmd, dlaw

    # -- the law, implemented by subclasses -------------------------------------------
    @abstractmethod
    def _reset_law(self, x1: float, x2: float, x3: float, x4: float) -> None:
        """Reset the law's own state (integrals, observers)."""

    @abstractmethod
    def _step(self, x1: float, x2: float, x3: float, x4: float, propagate: bool) -> Command:
        """Advance the law's state by one sample if ``propagate``; return the command."""

    @abstractmethod
    def _ct_law_init(self, x: Sequence[float]) -> list[float]:
        """Initial continuous-time state of the law."""

    @abstractmethod
    def _ct_law_eval(
        self, x1: float, x2: float, x3: float, x4: float, z: Sequence[float]
    ) -> tuple[Command, list[float]]:
        """Command and the law's ż, given the rates in use."""
