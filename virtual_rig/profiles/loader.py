"""Load a rig profile from TOML (stdlib ``tomllib``) and validate every field.

Every error a user can hit names the file, the ``[section] key``, the bad value and
what is allowed, e.g.::

    rig.toml: [actuator] i_cont = -0.6: must be a finite number > 0 (A)

Unknown sections and keys are errors too, so that a typo cannot silently fall back
to a default.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import fields, replace
from importlib import resources
from pathlib import Path
from typing import Any, cast

from virtual_rig.profiles.schema import (
    ActuatorParams,
    AuthParams,
    CanopenParams,
    FrictionParams,
    IntegratorParams,
    MechanicsParams,
    NodeParams,
    RigProfile,
    SensorParams,
    TrackParams,
)

_SECTIONS = (
    "profile",
    "mechanics",
    "friction",
    "actuator",
    "track",
    "sensors",
    "integrator",
    "nodes",
    "auth",
    "canopen",
)


class ProfileError(ValueError):
    """A profile file is missing, unreadable, or holds a value that is not allowed."""


def bundled_profiles() -> list[str]:
    """Names of the profiles shipped in ``virtual_rig/profiles/*.toml``."""
    folder = resources.files("virtual_rig.profiles")
    return sorted(
        p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml")
    )


def load_profile(name_or_path: str | os.PathLike[str]) -> RigProfile:
    """Load a profile by bundled name (``"paper"``, ``"rig"``) or by path to a TOML file.

    Args:
        name_or_path: a bundled profile name, or a path (anything containing a path
            separator or ending in ``.toml`` is taken as a path).

    Returns:
        The validated profile.

    Raises:
        ProfileError: the name is unknown, the file cannot be read or parsed, or a
            value is not allowed (the message names file, key, value and the rule).
    """
    text = os.fspath(name_or_path)
    if text.endswith(".toml") or os.sep in text or "/" in text:
        path = Path(text)
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise ProfileError(f"{path}: cannot read rig profile: {exc.strerror}") from exc
        return _parse(raw, str(path))
    names = bundled_profiles()
    if text not in names:
        raise ProfileError(
            f"unknown rig profile {text!r}: bundled profiles are {', '.join(names)}; "
            "or give a path to a .toml file"
        )
    resource = resources.files("virtual_rig.profiles") / f"{text}.toml"
    return _parse(resource.read_bytes(), str(resource))


def profile_from_mapping(data: Mapping[str, Any], source: str) -> RigProfile:
    """Validate an already-parsed TOML document (``source`` names it in errors)."""
    return _Validator(source).profile(data)


def _parse(raw: bytes, source: str) -> RigProfile:
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ProfileError(f"{source}: not a valid TOML file: {exc}") from exc
    return profile_from_mapping(data, source)


def _within(lo: float, hi: float) -> Callable[[float], bool]:
    """The check ``lo <= v <= hi``."""
    return lambda v: lo <= v <= hi


class _Validator:
    """Pulls typed, range-checked fields out of a TOML document, one section at a time."""

    def __init__(self, source: str) -> None:
        self.source = source

    # -- helpers ---------------------------------------------------------------------

    def _fail(self, section: str, key: str, value: object, rule: str) -> ProfileError:
        return ProfileError(f"{self.source}: [{section}] {key} = {value!r}: {rule}")

    def _section(self, data: Mapping[str, Any], name: str) -> dict[str, Any]:
        if name not in data:
            raise ProfileError(f"{self.source}: missing section [{name}]")
        value = data[name]
        if not isinstance(value, dict):
            raise ProfileError(f"{self.source}: [{name}] must be a table, got {value!r}")
        return cast(dict[str, Any], value)

    def _no_extra(self, sec: Mapping[str, Any], name: str, allowed: tuple[str, ...]) -> None:
        for key in sec:
            if key not in allowed:
                raise self._fail(
                    name, key, sec[key], f"unknown key; allowed keys are {', '.join(allowed)}"
                )

    def _get(self, sec: Mapping[str, Any], name: str, key: str) -> object:
        if key not in sec:
            raise ProfileError(f"{self.source}: [{name}] {key} is missing")
        return cast(object, sec[key])

    def _float(
        self,
        sec: Mapping[str, Any],
        name: str,
        key: str,
        ok: Callable[[float], bool],
        rule: str,
    ) -> float:
        value = self._get(sec, name, key)
        # bool is an int subclass in Python: reject it explicitly.
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self._fail(name, key, value, f"must be a number: {rule}")
        number = float(value)
        if math.isnan(number) or not ok(number):
            raise self._fail(name, key, value, rule)
        return number

    def _int(
        self, sec: Mapping[str, Any], name: str, key: str, ok: Callable[[int], bool], rule: str
    ) -> int:
        value = self._get(sec, name, key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self._fail(name, key, value, f"must be an integer: {rule}")
        if not ok(value):
            raise self._fail(name, key, value, rule)
        return value

    def _bool(self, sec: Mapping[str, Any], name: str, key: str) -> bool:
        value = self._get(sec, name, key)
        if not isinstance(value, bool):
            raise self._fail(name, key, value, "must be true or false")
        return value

    def _str(self, sec: Mapping[str, Any], name: str, key: str) -> str:
        value = self._get(sec, name, key)
        if not isinstance(value, str) or not value.strip():
            raise self._fail(name, key, value, "must be a non-empty string")
        return value

    def _positive(self, sec: Mapping[str, Any], name: str, key: str, unit: str) -> float:
        return self._float(
            sec, name, key, lambda v: 0.0 < v < math.inf, f"must be a finite number > 0 ({unit})"
        )

    def _nonneg(self, sec: Mapping[str, Any], name: str, key: str, unit: str) -> float:
        return self._float(
            sec, name, key, lambda v: 0.0 <= v < math.inf, f"must be a finite number >= 0 ({unit})"
        )

    # -- sections --------------------------------------------------------------------

    def profile(self, data: Mapping[str, Any]) -> RigProfile:
        for key in data:
            if key not in _SECTIONS:
                raise ProfileError(
                    f"{self.source}: unknown section [{key}]; allowed sections are "
                    f"{', '.join(_SECTIONS)}"
                )
        head = self._section(data, "profile")
        self._no_extra(head, "profile", ("name", "description"))
        name = self._str(head, "profile", "name")
        description = self._str(head, "profile", "description")
        mechanics = self.mechanics(self._section(data, "mechanics"))
        friction = self.friction(self._section(data, "friction"))
        actuator = self.actuator(self._section(data, "actuator"))
        track = self.track(self._section(data, "track"))
        sensors = self.sensors(self._section(data, "sensors"))
        integrator = self.integrator(self._section(data, "integrator"))
        nodes = self.nodes(self._section(data, "nodes") if "nodes" in data else {})
        if nodes.quick_stop_current > actuator.i_peak:
            raise self._fail("nodes", "quick_stop_current", nodes.quick_stop_current,
                             f"must not exceed [actuator] i_peak = {actuator.i_peak} (A): the"
                             " drive cannot brake with more than its peak current")
        return RigProfile(
            name=name, description=description, mechanics=mechanics, friction=friction,
            actuator=actuator, track=track, sensors=sensors, integrator=integrator,
            nodes=nodes,
            auth=self.auth(self._section(data, "auth") if "auth" in data else {}),
            canopen=self.canopen(self._section(data, "canopen") if "canopen" in data else {}),
            source=self.source,
        )

    def mechanics(self, sec: Mapping[str, Any]) -> MechanicsParams:
        n = "mechanics"
        self._no_extra(sec, n, ("m_c", "m_p", "L", "g"))
        return MechanicsParams(
            m_c=self._positive(sec, n, "m_c", "kg"),
            m_p=self._positive(sec, n, "m_p", "kg; the pole's inertia must not vanish"),
            L=self._positive(sec, n, "L", "m, pole half length"),
            g=self._positive(sec, n, "g", "m/s²"),
        )

    def friction(self, sec: Mapping[str, Any]) -> FrictionParams:
        n = "friction"
        self._no_extra(sec, n, ("cart_viscous", "cart_coulomb", "coulomb_v_eps", "pivot_viscous"))
        return FrictionParams(
            cart_viscous=self._nonneg(sec, n, "cart_viscous", "N·s/m"),
            cart_coulomb=self._nonneg(sec, n, "cart_coulomb", "N"),
            coulomb_v_eps=self._float(
                sec,
                n,
                "coulomb_v_eps",
                lambda v: 1e-6 <= v <= 0.1,
                "must be between 1e-6 and 0.1 (m/s); smaller makes the ODE needlessly stiff",
            ),
            pivot_viscous=self._nonneg(sec, n, "pivot_viscous", "N·m·s/rad"),
        )

    def actuator(self, sec: Mapping[str, Any]) -> ActuatorParams:
        n = "actuator"
        model_value = self._get(sec, n, "model")
        if model_value not in ("ideal", "current_loop"):
            raise self._fail(n, "model", model_value, 'must be "ideal" or "current_loop"')
        if model_value == "ideal":
            self._no_extra(sec, n, ("model", "K_f"))
            return ActuatorParams(
                model="ideal",
                K_f=self._positive(sec, n, "K_f", "N/A; 1.0 makes the command a force in N"),
            )
        self._no_extra(
            sec,
            n,
            ("model", "K_f", "tau", "i_peak", "i_cont", "i2t_peak_time", "i2t_release_fraction"),
        )
        i_peak = self._positive(sec, n, "i_peak", "A")
        i_cont = self._float(
            sec,
            n,
            "i_cont",
            lambda v: 0.0 < v <= i_peak,
            f"must be > 0 and <= i_peak = {i_peak} (A)",
        )
        return ActuatorParams(
            model="current_loop",
            K_f=self._positive(sec, n, "K_f", "N/A"),
            tau=self._float(
                sec, n, "tau", lambda v: 0.0 <= v <= 0.1, "must be between 0 and 0.1 (s)"
            ),
            i_peak=i_peak,
            i_cont=i_cont,
            i2t_peak_time=self._positive(sec, n, "i2t_peak_time", "s"),
            i2t_release_fraction=self._float(
                sec,
                n,
                "i2t_release_fraction",
                lambda v: 0.0 <= v < 1.0,
                "must be >= 0 and < 1 (fraction of the I²t budget)",
            ),
        )

    def track(self, sec: Mapping[str, Any]) -> TrackParams:
        n = "track"
        if not self._bool(sec, n, "end_stops"):
            self._no_extra(sec, n, ("end_stops",))
            return TrackParams(end_stops=False)
        self._no_extra(sec, n, ("end_stops", "x_max", "k_stop", "stop_damping"))
        return TrackParams(
            end_stops=True,
            x_max=self._positive(sec, n, "x_max", "m, end-stop position from track centre"),
            k_stop=self._float(
                sec,
                n,
                "k_stop",
                lambda v: 1e3 <= v <= 1e9,
                "must be between 1e3 and 1e9 (N/m)",
            ),
            stop_damping=self._float(
                sec,
                n,
                "stop_damping",
                lambda v: 0.0 <= v <= 100.0,
                "must be between 0 and 100 (s/m, Hunt–Crossley λ)",
            ),
        )

    def sensors(self, sec: Mapping[str, Any]) -> SensorParams:
        n = "sensors"
        self._no_extra(
            sec,
            n,
            (
                "quantise",
                "counts_per_rev",
                "counts_per_m",
                "angle_sign",
                "position_sign",
                "angle_offset_counts",
                "position_offset_counts",
                "angle_noise_std_counts",
                "position_noise_std_counts",
                "reply_latency",
            ),
        )
        sign_rule = "must be 1 or -1"
        return SensorParams(
            quantise=self._bool(sec, n, "quantise"),
            counts_per_rev=self._int(
                sec, n, "counts_per_rev", lambda v: v > 0, "must be > 0 (counts/rev)"
            ),
            counts_per_m=self._positive(sec, n, "counts_per_m", "counts/m"),
            angle_sign=self._int(sec, n, "angle_sign", lambda v: v in (1, -1), sign_rule),
            position_sign=self._int(sec, n, "position_sign", lambda v: v in (1, -1), sign_rule),
            angle_offset_counts=self._int(
                sec, n, "angle_offset_counts", lambda v: True, "counts at θ = 0"
            ),
            position_offset_counts=self._int(
                sec, n, "position_offset_counts", lambda v: True, "counts at x_c = 0"
            ),
            angle_noise_std_counts=self._nonneg(sec, n, "angle_noise_std_counts", "counts"),
            position_noise_std_counts=self._nonneg(sec, n, "position_noise_std_counts", "counts"),
            reply_latency=self._float(
                sec,
                n,
                "reply_latency",
                lambda v: 0.0 <= v <= 0.1,
                "must be between 0 and 0.1 (s)",
            ),
        )

    def integrator(self, sec: Mapping[str, Any]) -> IntegratorParams:
        n = "integrator"
        self._no_extra(sec, n, ("max_substep", "contact_steps_per_period"))
        steps = 60
        if "contact_steps_per_period" in sec:
            steps = self._int(
                sec,
                n,
                "contact_steps_per_period",
                lambda v: 8 <= v <= 10_000,
                "must be between 8 and 10000",
            )
        return IntegratorParams(
            max_substep=self._float(
                sec,
                n,
                "max_substep",
                lambda v: 1e-6 <= v <= 0.01,
                "must be between 1e-6 and 0.01 (s)",
            ),
            contact_steps_per_period=steps,
        )

    def auth(self, sec: Mapping[str, Any]) -> AuthParams:
        """The optional ``[auth]`` section: off unless ``enabled = true`` with a
        ``key_file``; a relative key file is taken from the profile file's folder."""
        n = "auth"
        self._no_extra(sec, n, ("enabled", "key_file"))
        enabled = self._bool(sec, n, "enabled") if "enabled" in sec else False
        key_file = ""
        if "key_file" in sec:
            value = sec["key_file"]
            if not isinstance(value, str):
                raise self._fail(n, "key_file", value, "must be a path (a string)")
            key_file = value.strip()
        if enabled and not key_file:
            raise ProfileError(f"{self.source}: [auth] enabled = true needs key_file = the"
                               " path of a key file (make one with `hil keygen PATH`)")
        if key_file and not Path(key_file).is_absolute():
            source = Path(self.source)
            base = source.parent if source.is_file() else Path.cwd()
            key_file = str(base.resolve() / key_file)
        return AuthParams(enabled=enabled, key_file=key_file)

    def canopen(self, sec: Mapping[str, Any]) -> CanopenParams:
        """The optional ``[canopen]`` section (the ``cia402`` rig's commissioning)."""
        n = "canopen"
        self._no_extra(sec, n, tuple(f.name for f in fields(CanopenParams)))
        values: dict[str, Any] = {}
        if "rated_torque_mNm" in sec:
            values["rated_torque_mNm"] = self._int(
                sec, n, "rated_torque_mNm", lambda v: 1 <= v <= 0xFFFFFFFF,
                "must be between 1 and 4294967295 (mN: the motor's rated force, 0x6076)")
        for key in ("drive_node_id", "encoder_node_id"):
            if key in sec:
                values[key] = self._int(sec, n, key, lambda v: 1 <= v <= 127,
                                        "must be a CANopen node ID, 1..127")
        defaults = CanopenParams()
        drive = values.get("drive_node_id", defaults.drive_node_id)
        encoder = values.get("encoder_node_id", defaults.encoder_node_id)
        if drive == encoder:
            raise self._fail(n, "encoder_node_id", encoder, f"must differ from drive_node_id"
                             f" = {drive} (two nodes cannot share an ID)")
        return replace(defaults, **values)

    def nodes(self, sec: Mapping[str, Any]) -> NodeParams:
        """The optional ``[nodes]`` section; every key has the DBC's default."""
        n = "nodes"
        defaults = NodeParams()
        self._no_extra(sec, n, tuple(f.name for f in fields(NodeParams)))
        values: dict[str, Any] = {}
        if "command_delay" in sec:
            values["command_delay"] = self._float(
                sec, n, "command_delay", lambda v: 0.0 <= v < 0.01,
                "must be >= 0 and < 0.01 (s), less than one control period",
            )  # fmt: skip
        if "watchdog_periods" in sec:
            values["watchdog_periods"] = self._int(
                sec, n, "watchdog_periods", lambda v: 1 <= v <= 100_000,
                "must be between 1 and 100000 (control periods)",
            )  # fmt: skip
        if "e2e_error_limit" in sec:
            values["e2e_error_limit"] = self._int(
                sec, n, "e2e_error_limit", lambda v: 0 <= v <= 100_000,
                "must be between 0 (check off) and 100000 (rejected frames)",
            )  # fmt: skip
        for key in ("status_period", "estop_hold", "e2e_window", "button_repeat"):
            if key in sec:
                values[key] = self._float(
                    sec, n, key, lambda v: 1e-4 <= v <= 10.0, "must be between 1e-4 and 10 (s)"
                )
        if "overcurrent_margin" in sec:
            values["overcurrent_margin"] = self._nonneg(sec, n, "overcurrent_margin", "A")
        ranges = {  # the quick stop (SS1) and the drive's motor encoder
            "motor_counts_per_m": (1e2, 1e9, "counts/m"),
            "quick_stop_current": (1e-3, 1e3, "A"),
            "quick_stop_ramp": (1.0, 1e6, "A/s"),
            "quick_stop_gain": (1e-3, 1e4, "A per m/s"),
            "quick_stop_rest_speed": (1e-4, 1.0, "m/s"),
            "quick_stop_rest_time": (1e-3, 1.0, "s"),
            "quick_stop_timeout": (1e-3, 10.0, "s"),
        }
        for key, (lo, hi, unit) in ranges.items():
            if key in sec:
                values[key] = self._float(sec, n, key, _within(lo, hi),
                                          f"must be between {lo:g} and {hi:g} ({unit})")
        hold = values.get("estop_hold", defaults.estop_hold)
        repeat = values.get("button_repeat", defaults.button_repeat)
        if not hold > repeat:
            raise self._fail(n, "estop_hold", hold, f"must be longer than button_repeat ="
                             f" {repeat} s (else a fault reset could pass between two repeats"
                             " of a button still held)")
        return replace(defaults, **values)
