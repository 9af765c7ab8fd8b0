"""Offline closed-loop simulator of the paper's plant in the disturbed form (3).

The plant is the nominal model (34) plus the scenario's disturbances (see
``controller.scenarios``), integrated with fixed-step RK4 of step ``dt``. Two control
modes:

* ``continuous``: the controller's continuous-time realisation (``ct_eval``) is evaluated
  inside every RK4 stage, and its internal states (integrals, DOB, TD) are integrated
  together with the plant, as a Simulink continuous model would.
* ``sampled``: the discrete controller (``reset``/``update``) runs at ``control_period``
  behind a zero-order hold, which is what the real loop does. ``control_period`` must be
  an integer multiple of ``dt``.

In ``sampled`` mode an optional ``force_limit`` saturates the force the plant receives,
and the controller is told the applied force through ``report_applied`` (unless
``report_applied=False``, which exists to show what happens without it).

Records are taken on the ``dt`` grid: the state at the start of each step and the command
in force there (continuous: the command of the step's first stage). A run whose state or
force stops being finite (or leaves ``DIVERGENCE_BOUND``) ends there, with ``diverged_at``
set and the records cut at the last finite sample.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from controller.base import ControllerBase
from controller.checks import finite_positive
from controller.contract import Command, Measurement, VelocitySource
from controller.model import CartPoleParams, NominalModel
from controller.scenarios import Scenario

Mode = Literal["continuous", "sampled"]
MODES: tuple[Mode, ...] = ("continuous", "sampled")

#: |state component| beyond which a run counts as diverged (no real cart-pole gets there).
DIVERGENCE_BOUND = 1e6

#: Command fields recorded as arrays (``singular`` is recorded as a bool array).
DIAG_FIELDS = Command._fields


@dataclass
class SimResult:
    """A simulated trajectory on the dt grid.

    Attributes:
        controller: controller name.
        scenario: scenario name.
        mode: ``continuous`` or ``sampled``.
        dt: integration step, s; control_period: ZOH period (sampled mode), s.
        t: times, s, shape (N,).
        x: states [x1, x2, x3, x4], shape (N, 4).
        n_true: the true lumped disturbance (n1 + b1·w, n2 + b2·w), shape (N, 2).
        u_applied: the force the plant received (after ``force_limit``), N, shape (N,).
        diag: every :class:`Command` field as an array of shape (N,).
        diverged_at: time (s) at which the run diverged and stopped, or None.
    """

    controller: str
    scenario: str
    mode: str
    dt: float
    control_period: float
    t: np.ndarray
    x: np.ndarray
    n_true: np.ndarray
    u_applied: np.ndarray
    diag: dict[str, np.ndarray] = field(default_factory=dict)
    diverged_at: float | None = None

    @property
    def u(self) -> np.ndarray:
        """The force, N."""
        return self.diag["u"]

    @property
    def singular_samples(self) -> int:
        """How many records had the a1·b1 + a2·b2 guard active."""
        return int(np.count_nonzero(self.diag["singular"]))


def _check(dt: float, duration: float, control_period: float, mode: str) -> int:
    if mode not in MODES:
        raise ValueError(f"mode = {mode!r}; choose one of {', '.join(MODES)}")
    for name, v in (("dt", dt), ("duration", duration), ("control_period", control_period)):
        finite_positive(name, v, unit="s")
    ratio = control_period / dt
    if mode == "sampled" and (ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-9):
        raise ValueError(
            f"control_period = {control_period} s must be an integer multiple of dt = {dt} s"
            " (the plant is integrated in whole RK4 steps between control samples)"
        )
    return max(1, round(ratio))


def simulate(
    controller: ControllerBase,
    scenario: Scenario,
    mode: Mode = "continuous",
    dt: float = 1e-3,
    duration: float = 10.0,
    control_period: float = 1e-3,
    plant: CartPoleParams | None = None,
    force_limit: float | None = None,
    report_applied: bool = True,
    sensor: Callable[[float, float], tuple[float, float]] | None = None,
    actuator: Callable[[float], float] | None = None,
) -> SimResult:
    """Run one closed-loop simulation.

    Args:
        controller: a controller (its own ``dt`` must equal ``control_period`` in
            ``sampled`` mode; in ``continuous`` mode it is unused).
        scenario: initial state and disturbances.
        mode: see the module docstring.
        dt: RK4 step, s.
        duration: simulated time, s.
        control_period: ZOH period in ``sampled`` mode, s.
        plant: the simulated plant's nominal parameters (default: the controller's).
        force_limit: saturation of the applied force, N (``sampled`` mode only).
        report_applied: tell the controller the applied force (``sampled`` mode).
        sensor: maps the true (x1, x3) to what the controller measures (``sampled``
            mode), e.g. an encoder's quantisation; default: exact.
        actuator: maps the (limited) commanded force to the applied one (``sampled``
            mode), e.g. a drive's current resolution; default: exact.

    Returns:
        The recorded :class:`SimResult`.

    Raises:
        ValueError: on inconsistent timing arguments.
    """
    ratio = _check(dt, duration, control_period, mode)
    if mode == "sampled" and abs(controller.dt - control_period) > 1e-12:
        raise ValueError(
            f"controller dt = {controller.dt} s differs from control_period ="
            f" {control_period} s; build the controller with dt = control_period"
        )
    if mode != "sampled" and (sensor is not None or actuator is not None):
        raise ValueError("sensor and actuator models need mode 'sampled'")
    if force_limit is not None and (mode != "sampled" or not force_limit > 0):
        raise ValueError(
            f"force_limit = {force_limit!r}: needs mode 'sampled' and a value > 0 N"
        )
    model = NominalModel(plant if plant is not None else controller.plant)
    n_steps = round(duration / dt)
    x = [float(v) for v in scenario.x0]
    t_rec = np.empty(n_steps + 1)
    x_rec = np.empty((n_steps + 1, 4))
    n_rec = np.empty((n_steps + 1, 2))
    ua_rec = np.empty(n_steps + 1)
    cmds: list[Command] = []
    diverged_at: float | None = None
    terms = model.terms
    dist_n = scenario.n
    dist_w = scenario.w

    def plant_rhs(t: float, s: list[float], u: float) -> tuple[float, float, float, float]:
        f1, b1, f2, b2 = terms(s[0], s[1])
        n1, n2 = dist_n(t, s[0], s[2])
        uw = u + dist_w(t)
        return s[1], f1 + b1 * uw + n1, s[3], f2 + b2 * uw + n2

    def diverged(s: list[float], u: float) -> bool:
        bound = DIVERGENCE_BOUND
        return not (abs(s[0]) < bound and abs(s[1]) < bound and abs(s[2]) < bound
                    and abs(s[3]) < bound and abs(u) < math.inf)

    def record(k: int, t: float, s: list[float], cmd: Command, u_applied: float) -> None:
        t_rec[k] = t
        ua_rec[k] = u_applied
        x_rec[k] = s
        _, b1, _, b2 = terms(s[0], s[1])
        n1, n2 = dist_n(t, s[0], s[2])
        w = dist_w(t)
        n_rec[k, 0] = n1 + b1 * w
        n_rec[k, 1] = n2 + b2 * w
        cmds.append(cmd)

    if mode == "continuous":
        z = controller.ct_init(x)
        nx = 4
        ct_eval = controller.ct_eval

        def rhs(t: float, X: list[float]) -> tuple[Command, list[float]]:
            s = X[:nx]
            cmd, dz = ct_eval(s, X[nx:])
            return cmd, [*plant_rhs(t, s, cmd.u), *dz]

        X = x + z
        for k in range(n_steps + 1):
            t = k * dt
            cmd, k1 = rhs(t, X)
            if diverged(X, cmd.u):
                diverged_at = t
                break
            record(k, t, X[:nx], cmd, cmd.u)
            if k == n_steps:
                break
            h2 = 0.5 * dt
            _, k2 = rhs(t + h2, [a + h2 * b for a, b in zip(X, k1, strict=True)])
            _, k3 = rhs(t + h2, [a + h2 * b for a, b in zip(X, k2, strict=True)])
            _, k4 = rhs(t + dt, [a + dt * b for a, b in zip(X, k3, strict=True)])
            h6 = dt / 6.0
            X = [
                a + h6 * (b + 2.0 * c + 2.0 * d + e)
                for a, b, c, d, e in zip(X, k1, k2, k3, k4, strict=True)
            ]
    else:
        use_td = controller.velocity is VelocitySource.TD
        nan = math.nan

        sense = sensor if sensor is not None else (lambda th, xc: (th, xc))

        def measure(s: list[float]) -> Measurement:
            th, xc = sense(s[0], s[2])
            return Measurement(th, xc, nan, nan) if use_td else Measurement(
                th, xc, s[1], s[3]
            )

        lim = force_limit if force_limit is not None else math.inf
        act = actuator if actuator is not None else (lambda u: u)

        def control(s: list[float]) -> tuple[Command, float]:
            c = controller.update(measure(s))
            applied = act(min(lim, max(-lim, c.u)))
            if report_applied:
                controller.report_applied(applied)
            return c, applied

        controller.reset(measure(x))
        for k in range(n_steps + 1):
            t = k * dt
            if k % ratio == 0:
                if diverged(x, 0.0):
                    diverged_at = t
                    break
                cmd, u = control(x)
            if diverged(x, cmd.u):
                diverged_at = t
                break
            record(k, t, x, cmd, u)
            if k == n_steps:
                break
            h2 = 0.5 * dt
            a1 = plant_rhs(t, x, u)
            a2 = plant_rhs(t + h2, [p + h2 * q for p, q in zip(x, a1, strict=True)], u)
            a3 = plant_rhs(t + h2, [p + h2 * q for p, q in zip(x, a2, strict=True)], u)
            a4 = plant_rhs(t + dt, [p + dt * q for p, q in zip(x, a3, strict=True)], u)
            h6 = dt / 6.0
            x = [
                p + h6 * (q + 2.0 * r + 2.0 * s + v)
                for p, q, r, s, v in zip(x, a1, a2, a3, a4, strict=True)
            ]

    diag = {name: np.array([getattr(c, name) for c in cmds]) for name in DIAG_FIELDS}
    n = len(cmds)
    return SimResult(
        controller=controller.name,
        scenario=scenario.name,
        mode=mode,
        dt=dt,
        control_period=control_period,
        t=t_rec[:n],
        x=x_rec[:n],
        n_true=n_rec[:n],
        u_applied=ua_rec[:n],
        diag=diag,
        diverged_at=diverged_at,
    )
