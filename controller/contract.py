"""The one controller contract shared by every controller in this package.

A controller is a discrete-time object with explicit state (Drake's LeafSystem habit):

* ``reset(m)`` initialises every internal state (TD, DOB, integral surfaces) from the
  measurement m, taken at sample k0;
* ``update(m)`` is called once per sample, starting with the reset sample itself, and
  returns a :class:`Command`;
* ``report_applied(u)`` tells the controller the force that was *actually* applied
  from this sample on (after saturation, slew limiting or a stop). Observers predict with
  it, so saturation is not misread as a disturbance. Without a report, the commanded
  force is assumed.

It never reads a clock and never touches I/O: the sample period ``dt`` is configuration.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import NamedTuple, Protocol

_NAN = math.nan


class Measurement(NamedTuple):
    """One sample of the plant, in the paper's convention (SI).

    Attributes:
        x1: pendulum angle θ from upright, rad (positive leaning towards −x).
        x3: cart position from track centre, m.
        x2: θ̇ in rad/s, when the caller measures it (ignored with a TD velocity source).
        x4: ẋ_c in m/s, likewise.
    """

    x1: float
    x3: float
    x2: float = _NAN
    x4: float = _NAN


class Command(NamedTuple):
    """A controller's output: the force and its diagnostics.

    Attributes:
        u: force on the cart, N (before any limiting by the caller).
        s1, s2: integral sliding surfaces (9) (the plain positions x1, x3 when λ = 0).
        S_sosl1, S_sosl2: first-level surfaces (10) (s1, s2 of (35)/(36) for HSM/HFTSM).
        S: second-level surface (14).
        u_eq1, u_eq2, u_sw: equivalent controls (11), (12) and switching control (18), N.
        n1_hat, n2_hat: disturbance estimates of (5) (0 without an observer).
        x2, x4: the rates the law used (TD estimates or the caller's), rad/s and m/s.
        denom: a1·b1 + a2·b2 of (18)/(19), unguarded (1/kg scale).
        singular: True when |denom| was below its guard floor.

    Controllers without sliding variables (LQR) report NaN for them.
    """

    u: float
    s1: float
    s2: float
    S_sosl1: float
    S_sosl2: float
    S: float
    u_eq1: float
    u_eq2: float
    u_sw: float
    n1_hat: float
    n2_hat: float
    x2: float
    x4: float
    denom: float
    singular: bool


_new_tuple = tuple.__new__


def command(*, u: float, s1: float, s2: float, S_sosl1: float, S_sosl2: float, S: float,
            u_eq1: float, u_eq2: float, u_sw: float, n1_hat: float, n2_hat: float,
            x2: float, x4: float, denom: float, singular: bool) -> Command:
    """A :class:`Command` from keywords, for the hot path: equal to ``Command(...)`` of the
    same keywords (tested), at a third of its cost (a NamedTuple's generated ``__new__``
    called with keywords costs ~1 µs on the CI machine, more than the law's arithmetic)."""
    return _new_tuple(Command, (u, s1, s2, S_sosl1, S_sosl2, S, u_eq1, u_eq2, u_sw, n1_hat,
                                n2_hat, x2, x4, denom, singular))


class VelocitySource(Enum):
    """Where a controller takes θ̇ and ẋ_c from."""

    TD = "td"  #: TANH tracking differentiators (4) on the measured positions
    MEASURED = "measured"  #: the caller's Measurement.x2 / x4
    #: the extended state observer on the positions (``controller.eso``; not the paper's)
    ESO = "eso"


class Controller(Protocol):
    """The contract every controller implements (see the module docstring)."""

    name: str
    dt: float

    def reset(self, m: Measurement) -> None:
        """Initialise all internal state from the measurement m."""
        ...

    def update(self, m: Measurement, periods: int = 1) -> Command:
        """Advance one sample, ``periods`` sample periods after the last one, and return
        the command for it."""
        ...

    def report_applied(self, u: float) -> None:
        """Report the force actually applied from this sample on, N."""
        ...
