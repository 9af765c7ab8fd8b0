"""The extended state observers (controller/eso.py): gains, convergence, coupling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.contract import Measurement
from controller.eso import MAX_OMEGA_DT, ESOGains, ExtendedStateObserver, _Channel
from controller.model import CartPoleParams, NominalModel
from controller.registry import make_controller

DT = 1e-3
MODEL = NominalModel(CartPoleParams.paper())


def _error_map(ch: _Channel) -> np.ndarray:
    """The channel's one-step map of (z1..z4) with the measurement y = 0 and a = 0: the
    error dynamics (I − K·C)·Φ."""
    cols = []
    for j in range(4):
        z = [0.0] * 4
        z[j] = 1.0
        ch.z1, ch.z2, ch.z3, ch.z4 = z
        ch.a = 0.0
        ch.update(0.0)
        cols.append([ch.z1, ch.z2, ch.z3, ch.z4])
    return np.array(cols).T


@pytest.mark.parametrize("omega", [4.0, 8.0, 100.0, 300.0])
def test_a_channels_poles_are_all_at_the_image_of_minus_omega(omega: float) -> None:
    # the discrete image of (s + ω)⁴: four poles at e^(−ω·dt) (a 4-fold root, so the
    # computed eigenvalues scatter by ~ε^(1/4) around it)
    ch = _Channel(omega, DT)
    eig = np.linalg.eigvals(_error_map(ch))
    assert np.allclose(eig, math.exp(-omega * DT), atol=1e-3)
    # and the gains tend to the continuous ones times dt as ω·dt → 0
    if omega * DT < 0.01:
        assert ch.k1 == pytest.approx(ch.l1 * DT, rel=0.02)
        assert ch.k2 == pytest.approx(ch.l2 * DT, rel=0.02)


def test_a_constant_and_a_ramp_disturbance_are_followed_without_steady_error() -> None:
    # ÿ = a + n(t) with the model a known exactly: n = 0.5 + 0.2·t (a ramp)
    ch = _Channel(20.0, DT)
    y, v = 0.1, 0.0
    ch.reset(y, v)
    for k in range(8000):
        n = 0.5 + 0.2 * k * DT
        a = -2.0 * y  # some known model acceleration
        ch.a = a
        v += DT * (a + n)
        y += DT * v
        ch.update(y)
    assert ch.z3 == pytest.approx(0.5 + 0.2 * 8000 * DT, abs=2e-3)  # fourth order: no lag
    assert ch.z2 == pytest.approx(v, abs=1e-4)


def _plant_run(force_on_cart: float, n1_pole: float, steps: int = 6000) -> ExtendedStateObserver:
    """The nominal model (34), balanced by the LQR reference on the true state, with a
    constant force on the cart (b1·F, b2·F in the two channels) and a disturbance of the
    pole's own; the observer is fed the positions and the LQR's force."""
    lqr = make_controller("lqr", CartPoleParams.paper(), DT, "measured")
    eso = ExtendedStateObserver(ESOGains(8.0, 100.0), DT, MODEL)
    th, om, x, v = 0.02, 0.0, 0.0, 0.0
    eso.reset(th, om, x, v)
    lqr.reset(Measurement(th, x, om, v))
    for _ in range(steps):
        u = lqr.update(Measurement(th, x, om, v)).u
        eso.set_applied(u)
        f1, b1, f2, b2 = MODEL.terms(th, om)
        a1 = f1 + b1 * (u + force_on_cart) + n1_pole
        a2 = f2 + b2 * (u + force_on_cart)
        th += DT * om
        x += DT * v
        om += DT * a1
        v += DT * a2
        eso.update(th, x)
    return eso


def test_a_force_on_the_cart_is_seen_in_both_channels_through_the_model() -> None:
    eso = _plant_run(force_on_cart=0.3, n1_pole=0.0)
    th = eso.th.z1
    _f1, b1, _f2, b2 = MODEL.terms(th, eso.x2)
    assert eso.n2 == pytest.approx(b2 * 0.3, rel=0.02)
    assert eso.n1 == pytest.approx(b1 * 0.3, rel=0.05)
    # the angle's own estimate is left with (almost) nothing: the coupling carries it
    assert abs(eso.th.z3) < 0.05 * abs(b1 * 0.3)


def test_a_disturbance_of_the_pole_alone_stays_in_the_angle_channel() -> None:
    eso = _plant_run(force_on_cart=0.0, n1_pole=0.4)
    assert eso.n1 == pytest.approx(0.4, rel=0.05)
    assert abs(eso.n2) < 0.02


def test_bandwidths_too_fast_for_the_period_are_refused_with_the_remedy() -> None:
    with pytest.raises(ValueError, match=r"omega_x = 400.0 rad/s at dt = 0.001 s.*shorter"):
        ExtendedStateObserver(ESOGains(8.0, 400.0), DT, MODEL)
    assert ESOGains().omega_x < MAX_OMEGA_DT * 1e3  # the defaults hold at 1 kHz
    with pytest.raises(ValueError, match=r"ESOGains\.omega_theta = nan"):
        ESOGains(math.nan, 100.0)
