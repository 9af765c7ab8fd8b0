"""Nominal cart-pole model of the paper, equation (34).

State ``x = [x1, x2, x3, x4] = [θ, θ̇, x_c, ẋ_c]`` in rad, rad/s, m, m/s. The paper's
angle is measured from upright and is positive when the pole leans towards negative
cart position: in (34) a positive force on the cart accelerates x1 positively
(b1 > 0 near upright). ``L`` is the pole's *half* length (the 4/3 factor of a uniform
rod about its end) and ``m_t = m_c + m_p``.

This is the model the controllers *assume*. The virtual rig integrates its own,
independently written plant; only tests compare the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.checks import finite_positive


@dataclass(frozen=True, slots=True)
class CartPoleParams:
    """Nominal plant parameters (SI).

    The defaults are the paper's simulation plant (Section 4, used in (34)), so
    ``CartPoleParams()`` is that plant.

    Attributes:
        m_c: cart mass, kg.
        m_p: pole mass, kg.
        L: pole half length (pivot to centre of mass), m.
        g: gravitational acceleration, m/s².
    """

    m_c: float = 1.0
    m_p: float = 0.05
    L: float = 0.5
    g: float = 9.8

    def __post_init__(self) -> None:
        for name, unit in (("m_c", "kg"), ("m_p", "kg"), ("L", "m"), ("g", "m/s²")):
            finite_positive(f"CartPoleParams.{name}", getattr(self, name), unit=unit)

    @classmethod
    def paper(cls) -> CartPoleParams:
        """The paper's simulation plant (Section 4): the defaults."""
        return cls()

    @property
    def m_t(self) -> float:
        """Total mass m_t = m_c + m_p, kg."""
        return self.m_c + self.m_p


class NominalModel:
    """Evaluates f1', b1, f2', b2 of (34) at a state; hot-path friendly (plain floats).

    Only x1 and x2 enter (34): the cart position and velocity do not appear.
    """

    __slots__ = ("_L", "_g", "_k43mt", "_m_p", "_m_t", "_mpL", "_mpg", "_mtg", "params")

    def __init__(self, params: CartPoleParams) -> None:
        self.params = params
        self._L = params.L
        self._g = params.g
        self._m_p = params.m_p
        self._m_t = params.m_t
        self._mpL = params.m_p * params.L
        self._mtg = params.m_t * params.g
        self._mpg = params.m_p * params.g
        self._k43mt = 4.0 / 3.0 * params.m_t

    def terms(self, x1: float, x2: float) -> tuple[float, float, float, float]:
        """Return ``(f1', b1, f2', b2)`` of (34) at pendulum angle x1 (rad), rate x2 (rad/s).

        Units: f1' rad/s², b1 rad/(s²·N), f2' m/s², b2 m/(s²·N).
        """
        s = math.sin(x1)
        c = math.cos(x1)
        den = self._k43mt - self._m_p * c * c  # (4/3) m_t - m_p cos² x1, always > m_c/3 > 0
        x2sq = x2 * x2
        f1 = (self._mtg * s - self._mpL * s * c * x2sq) / (self._L * den)
        b1 = c / (self._L * den)
        f2 = (-4.0 / 3.0 * self._mpL * x2sq * s + self._mpg * s * c) / den
        b2 = 4.0 / (3.0 * den)
        return f1, b1, f2, b2

    def linearised(self) -> tuple[list[list[float]], list[float]]:
        """(A, B) of (3) with n = 0, linearised at the upright equilibrium x = 0.

        Returns plain lists so that this module stays free of numpy.
        """
        den0 = self._k43mt - self._m_p
        a21 = self._mtg / (self._L * den0)
        a41 = self._mpg / den0
        A = [
            [0.0, 1.0, 0.0, 0.0],
            [a21, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [a41, 0.0, 0.0, 0.0],
        ]
        B = [0.0, 1.0 / (self._L * den0), 0.0, 4.0 / (3.0 * den0)]
        return A, B
