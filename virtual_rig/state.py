"""The virtual rig's truth record: what the plant really did, for logs and tests."""

from __future__ import annotations

from typing import NamedTuple


class RigState(NamedTuple):
    """True state of the virtual rig at one instant (a NamedTuple: cheap to build per period).

    Angles use the paper's convention: θ from upright, positive when the pole leans
    towards −x.

    Attributes:
        t: plant time since reset, s.
        theta: pole angle θ (x1), rad.
        omega: pole rate θ̇ (x2), rad/s.
        x: cart position x_c from track centre (x3), m.
        v: cart velocity ẋ_c (x4), m/s.
        current: instantaneous motor current, A.
        force: motor force on the cart K_f · current, N.
        n1: true lumped disturbance on θ̈ in the paper's form (3), rad/s²:
            θ̈ − (f1'(x) + b1(x)·force), with f1', b1 the frictionless nominal dynamics
            of the rig's own masses.
        n2: the same for ẍ_c, m/s².
        contact: True if the cart touched an end stop during the last advance
            (or touches one now).
    """

    t: float
    theta: float
    omega: float
    x: float
    v: float
    current: float
    force: float
    n1: float
    n2: float
    contact: bool
