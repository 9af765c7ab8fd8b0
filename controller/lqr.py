"""LQR on the linearised nominal model: a well-known fourth reference beside the paper's
three sliding-mode controllers.

The plant (34) is linearised at the upright equilibrium (``NominalModel.linearised``) and
the continuous-time algebraic Riccati equation ``AᵀP + PA - PBR⁻¹BᵀP + Q = 0`` is solved
with scipy; ``u = -K·x`` with ``K = R⁻¹BᵀP``. The gain is computed once, at construction;
the hot path is a four-term dot product.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_are

from controller.base import ControllerBase
from controller.checks import finite_positive
from controller.contract import Command, VelocitySource, command
from controller.eso import ESOGains
from controller.model import CartPoleParams, NominalModel
from controller.observer import TanhGains

_NAN = math.nan


@dataclass(frozen=True, slots=True)
class LQRParams:
    """LQR weights: ``Q = diag(q)`` on ``[x1, x2, x3, x4]`` and scalar R on u (N²).

    The defaults weight angle and cart position so that both settle within a few seconds
    from the paper's 30° start; they are not fitted to any published number.
    """

    q: tuple[float, float, float, float] = (100.0, 1.0, 10.0, 1.0)
    r: float = 1.0

    def __post_init__(self) -> None:
        if len(self.q) != 4:
            raise ValueError(f"LQRParams.q = {self.q!r}: need four finite weights >= 0")
        for i, v in enumerate(self.q):
            finite_positive(f"LQRParams.q[{i}]", v, allow_zero=True)
        finite_positive("LQRParams.r", self.r)

    @classmethod
    def table1(cls) -> LQRParams:
        """Not in the paper's Table 1: the defaults (for a uniform preset API)."""
        return cls()

    def gain(self, plant: CartPoleParams) -> tuple[float, float, float, float]:
        """The state-feedback gain K (N per state unit) for the nominal plant."""
        A, B = NominalModel(plant).linearised()
        a = np.array(A)
        b = np.array(B).reshape(4, 1)
        P = solve_continuous_are(a, b, np.diag(self.q), np.array([[self.r]]))
        K = (b.T @ P / self.r).ravel()
        return float(K[0]), float(K[1]), float(K[2]), float(K[3])

    def build(
        self,
        plant: CartPoleParams,
        dt: float,
        velocity: VelocitySource = VelocitySource.MEASURED,
        td_gains: TanhGains | None = None,
        eso_gains: ESOGains | None = None,
    ) -> LQR:
        """The LQR controller for this parameter set."""
        return LQR(self, plant, dt, velocity, td_gains, eso_gains)


class LQR(ControllerBase):
    """``u = -K·[x1, x2, x3, x4]``; sliding diagnostics are NaN, n̂ are 0."""

    name = "LQR"

    def __init__(
        self,
        params: LQRParams,
        plant: CartPoleParams,
        dt: float,
        velocity: VelocitySource = VelocitySource.MEASURED,
        td_gains: TanhGains | None = None,
        eso_gains: ESOGains | None = None,
    ) -> None:
        super().__init__(plant, dt, velocity, td_gains, eso_gains)
        self.params = params
        self.K = params.gain(plant)

    def _law(self, x1: float, x2: float, x3: float, x4: float) -> Command:
        k1, k2, k3, k4 = self.K
        u = -(k1 * x1 + k2 * x2 + k3 * x3 + k4 * x4)
        n = _NAN  # no sliding variables
        return command(
            u=u, s1=n, s2=n, S_sosl1=n, S_sosl2=n, S=n, u_eq1=n, u_eq2=n, u_sw=n,
            n1_hat=0.0, n2_hat=0.0, x2=x2, x4=x4, denom=n, singular=False,
        )

    def _reset_law(self, x1: float, x2: float, x3: float, x4: float) -> None:
        return None

    def _step(self, x1: float, x2: float, x3: float, x4: float, propagate: bool) -> Command:
        return self._law(x1, x2, x3, x4)

    def _ct_law_init(self, x: Sequence[float]) -> list[float]:
        return []

    def _ct_law_eval(
        self, x1: float, x2: float, x3: float, x4: float, z: Sequence[float]
    ) -> tuple[Command, list[float]]:
        return self._law(x1, x2, x3, x4), []
