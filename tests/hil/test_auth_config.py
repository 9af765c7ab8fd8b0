"""[auth] in a run profile, `hil keygen`, and the bridge's errors for a key it cannot use."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from drivers.secoc import read_key, write_key
from hil import app
from hil.cli import main
from hil.config import ConfigError, bundled_profiles, load_config


def test_shipped_profiles_have_auth_off() -> None:
    for name in bundled_profiles():
        cfg = load_config(name)
        assert not cfg.auth.enabled and not cfg.auth.key_file, name


def test_a_relative_key_file_is_taken_from_the_profile_folder(tmp_path: Path) -> None:
    profile = tmp_path / "mine.toml"
    sim = Path(str(app.__file__)).parent / "profiles" / "sim.toml"
    profile.write_text(sim.read_text() + '\n[auth]\nenabled = true\nkey_file = "keys/rig.key"\n')
    cfg = load_config(profile)
    assert cfg.auth.enabled and cfg.auth.key_file == str(tmp_path / "keys" / "rig.key")
    # the effective configuration a log keeps (and a replay rebuilds from) holds the path,
    # never the key
    assert cfg.to_mapping()["auth"] == {"enabled": True,
                                        "key_file": str(tmp_path / "keys" / "rig.key")}


def test_enabled_without_a_key_file_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"\[auth\] enabled = true needs key_file.*keygen"):
        load_config("sim", {"auth": {"enabled": True}})
    with pytest.raises(ConfigError, match=r"\[auth\] unknown key"):
        load_config("sim", {"auth": {"key": "x"}})


def test_a_key_file_the_bridge_cannot_use_stops_the_build(tmp_path: Path) -> None:
    cfg = load_config("sim", {"auth": {"enabled": True, "key_file": str(tmp_path / "no.key")},
                              "run": {"clock": "lockstep"}, "log": {"enabled": False},
                              "bus": {"channel": "auth-config-missing", "ignore_config": True}})
    with pytest.raises(app.HilError, match=r"\[auth\] key_file: key file .* does not exist"):
        app.build(cfg)
    bad = tmp_path / "bad.key"
    bad.write_text("abc\n")
    bad.chmod(0o600)
    with pytest.raises(app.HilError, match="not hex text"):
        app.auth_key(load_config("sim", {"auth": {"enabled": True, "key_file": str(bad)}}))


def test_hil_keygen_writes_a_private_key_and_refuses_to_overwrite(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "rig.key"
    assert main(["keygen", str(path)]) == 0
    key = read_key(path)
    if os.name == "posix":
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert "mode 0600" in capsys.readouterr().out
    assert main(["keygen", str(path)]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert read_key(path) == key
    assert main(["keygen", str(path), "--force"]) == 0
    assert read_key(path) != key


def test_a_group_readable_key_is_refused_by_the_bridge(tmp_path: Path) -> None:
    path = tmp_path / "rig.key"
    write_key(path)
    if os.name != "posix":
        pytest.skip("POSIX file modes")
    path.chmod(0o640)
    cfg = load_config("sim", {"auth": {"enabled": True, "key_file": str(path)}})
    with pytest.raises(app.HilError, match="chmod 600"):
        app.auth_key(cfg)


def test_hil_bench_has_rows_for_the_tag(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    assert main(["bench", "--only", "auth", "--quick", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)["results"]}
    for name in ("auth: sign a CURRENT_CMD", "auth: verify a CURRENT_CMD"):
        (row,) = [r for n, r in rows.items() if n.startswith(name)]
        assert row["unit"] == "us" and row["median"] > 0
