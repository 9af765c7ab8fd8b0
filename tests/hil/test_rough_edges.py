"""Issue 15's rough edges: each bad input gets one clear line and exit 2, no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


def _hil(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *argv], capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize(("argv", "needle"), [
    (["paper", "--duration", "0.1", "--out", "{file}"], "is a file: give a folder"),
    (["sim", "--lockstep", "--duration", "0.1", "--log-dir", "{file}"],
     "is a file: give a folder"),
    (["check", "--interface", "", "--channel", "", "--ignore-can-config"],
     "no CAN interface: give --interface"),
    (["sim", "--lockstep", "--live", "--no-log"], "live = true needs the run log"),
    (["sim", "--lockstep", "--live", "--live-port", "70000"], "a TCP port, 0-65535"),
])
def test_a_bad_input_is_one_clear_line_and_exit_2(tmp_path: Path, argv: list[str],
                                                 needle: str) -> None:
    file = tmp_path / "a-file"
    file.write_text("not a folder")
    p = _hil(*(a.replace("{file}", str(file)) for a in argv))
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert needle in p.stderr and "Traceback" not in p.stderr, p.stderr[-2000:]
    assert file.read_text() == "not a folder"  # and the file is left alone


def test_replay_of_an_mcap_the_bridge_did_not_write_says_so(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel("/foo", "json", w.register_schema("x", "jsonschema", b"{}"))
        w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    p = _hil("replay", str(path))
    assert p.returncode == 2, p.stderr
    assert "not a pendulum-hil run log" in p.stderr and "/foo" in p.stderr
    assert "older bridge" not in p.stderr


def test_a_run_with_no_rig_on_the_bus_fails_and_says_so() -> None:
    # a virtual channel nobody else is on: every SYNC goes unanswered
    p = _hil("run", "--interface", "virtual", "--channel", "pendulum-hil-lonely-test",
             "--ignore-can-config", "--duration", "0.5", "--no-log", "--auto-arm")
    assert p.returncode == 1, (p.returncode, p.stderr[-2000:])
    assert "no rig answered on virtual 'pendulum-hil-lonely-test'" in p.stderr
    assert "not one encoder sample" in p.stderr


@pytest.mark.parametrize("fmt", ["svg", "pdf"])
def test_report_figures_in_the_format_and_resolution_asked(tmp_path: Path, fmt: str) -> None:
    log = tmp_path / "run.mcap"
    assert _hil("sim", "--lockstep", "--duration", "0.6", "--log", str(log),
                "--ignore-can-config").returncode == 0
    p = _hil("report", str(log), "--out", str(tmp_path / "rep"), "--format", fmt,
             "--dpi", "72")
    assert p.returncode == 0, p.stderr
    from hil.report_figures import RUN_FIGURES

    written = sorted(x.name for x in (tmp_path / "rep").iterdir() if x.suffix == f".{fmt}")
    assert written == sorted(Path(n).with_suffix(f".{fmt}").name for n in RUN_FIGURES)
    head = (tmp_path / "rep" / f"dob.{fmt}").read_bytes()[:64]
    assert (b"<svg" in head or b"<?xml" in head) if fmt == "svg" else head.startswith(b"%PDF")


def test_the_figure_flags_are_the_styles_choices_and_bad_ones_are_refused() -> None:
    from hil.cli import build_parser
    from hil.figure_style import FORMATS, FigureStyle

    for command in ("paper", "report"):
        sub = next(a for a in build_parser()._subparsers._group_actions  # type: ignore[union-attr]
                   if a.choices and command in a.choices).choices[command]
        fmt = next(a for a in sub._actions if "--format" in a.option_strings)
        assert tuple(fmt.choices) == FORMATS
    with pytest.raises(ValueError, match=r"figure dpi 5: give a whole number in \[30, 1200\]"):
        FigureStyle(5)
    p = _hil("paper", "--duration", "0.1", "--no-figures", "--dpi", "5")
    assert p.returncode == 2 and "figure dpi 5" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("t", [0.02, 1.5, 2.95])
def test_a_trip_label_stays_inside_the_axes_wherever_the_trip_is(t: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.report_figures import trip_label

    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.set_xlim(0.0, 3.0)
    ax.set_ylim(-1.0, 7.0)
    trip_label(ax, t, 6.0, "trip STOPPING_DISTANCE: the cart at x = -0.289 m, 0.65 m/s"
               " towards -x, would stop at |x| = 0.300 m > 0.3 (quick stop 29.9 m/s²)", 0.0, 3.0)
    fig.canvas.draw()
    box = ax.texts[0].get_window_extent()
    frame = ax.get_window_extent()
    assert frame.x0 <= box.x0 and box.x1 <= frame.x1, (box, frame)
    assert frame.y0 <= box.y0 and box.y1 <= frame.y1, (box, frame)
    assert "0.300 m" in ax.texts[0].get_text()  # the whole reason, wrapped, not cut
    plt.close(fig)


def test_a_trip_of_a_starved_host_is_said_in_words() -> None:
    from hil.commands import host_starved
    from hil.loop_stats import LoopStats

    starved = LoopStats(cycles=900, overruns=40, missed_cycles=12, jitter_max_us=8300.0,
                        trip="OVERRUN", final_state="ESTOP")
    text = host_starved(starved, realtime=True)
    assert "could not keep up: 40 overruns, 12 missed periods" in text and "8.3 ms" in text
    assert "the host's own" in text and "--lockstep" in text
    other = LoopStats(cycles=900, overruns=3, trip="THETA_LIMIT", final_state="ESTOP")
    assert "may have come from that" in host_starved(other, realtime=True)
    assert host_starved(starved, realtime=False) == ""  # lockstep has no deadlines
    clean = LoopStats(cycles=900, trip="OVERRUN", final_state="ESTOP")
    assert host_starved(clean, realtime=True) == ""


def test_the_clock_probe_says_plainly_when_the_rate_cannot_be_held() -> None:
    from hil.clock_probe import ClockProbe, probe

    bad = ClockProbe(1e-3, 300, 4, 650e-6, 3.2e-3)
    assert not bad.holds
    assert "CANNOT HOLD 1000 Hz RIGHT NOW" in bad.verdict() and "--lockstep" in bad.verdict()
    good = ClockProbe(1e-3, 300, 0, 8e-6, 40e-6)
    assert good.holds and "can hold the rate now" in good.verdict()
    late = ClockProbe(1e-3, 300, 0, 300e-6, 900e-6)  # no period skipped, but late at p99
    assert not late.holds
    # the real clock: it waited the periods and measured them (whatever this machine does)
    seen = probe(1e-3, seconds=0.05)
    assert seen.periods == 50 and 0.0 <= seen.late_p99 <= seen.late_max


def test_a_real_time_run_prints_the_clock_check_first() -> None:
    p = _hil("sim", "--duration", "0.3", "--no-log", "--ignore-can-config")
    assert p.returncode in (0, 1), p.stderr  # 1: a loaded machine may trip, safely
    assert "clock check at 1000 Hz: 300 periods" in p.stderr
    assert p.stderr.index("clock check") < p.stderr.index("CHECKING")


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["sim", "--help"]])
def test_help_and_version_import_none_of_the_heavy_packages(argv: list[str]) -> None:
    # hil --help took 1.0 s, importing numpy, scipy and python-can for nothing
    code = ("import sys\nfrom hil.cli import main\ntry:\n    main(" + repr(argv) + ")\n"
            "except SystemExit:\n    pass\n"
            "print(sorted(m for m in ('numpy', 'scipy', 'can', 'cantools', 'mcap', 'matplotlib')"
            " if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "[]", p.stdout


def test_the_version_is_the_packages() -> None:
    from importlib.metadata import version

    p = _hil("--version")
    assert p.returncode == 0 and p.stdout.strip() == f"hil {version('pendulum-hil')}"


def test_the_parsers_choices_are_the_registrys() -> None:
    from controller import registry
    from hil.cli_args import OBSERVERS

    assert registry.OBSERVERS == OBSERVERS


def test_a_log_path_that_is_a_folder_is_refused_and_an_existing_file_is_kept(
        tmp_path: Path) -> None:
    p = _hil("sim", "--lockstep", "--duration", "0.1", "--log", str(tmp_path),
             "--ignore-can-config")
    assert p.returncode == 2 and "is a folder: give a file name" in p.stderr, p.stderr
    old = tmp_path / "x.mcap"
    old.write_bytes(b"an earlier run")
    p = _hil("sim", "--lockstep", "--duration", "0.1", "--log", str(old), "--ignore-can-config")
    assert p.returncode == 0, p.stderr
    assert f"{old} exists" in p.stderr and str(tmp_path / "x-1.mcap") in p.stderr
    assert old.read_bytes() == b"an earlier run" and (tmp_path / "x-1.mcap").stat().st_size


@pytest.mark.parametrize(("argv", "needle"), [
    (["paper", "--workers", "0"], "--workers: 0 must be at least 1"),
    (["paper", "--workers", "-1"], "--workers: -1 must be at least 1"),
    (["sim", "--lockstep", "--duration", "0.0001"], "shorter than one period"),
])
def test_numbers_that_would_do_nothing_are_refused(argv: list[str], needle: str) -> None:
    p = _hil(*argv)
    assert p.returncode == 2 and needle in p.stderr, p.stderr


def test_the_sim_header_says_the_scenario_and_whose_start_wins() -> None:
    p = _hil("sim", "--lockstep", "--scenario", "2", "--duration", "0.05", "--no-log",
             "--ignore-can-config")
    head = p.stderr.splitlines()[0]
    assert "scenario 2 (the paper's disturbances), start -30.0° (the profile's" in head
    assert "the paper's scenario 2 starts at -45.0°" in head


def test_bench_check_exits_1_on_a_missed_target_and_0_without_it(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from hil import bench

    missed = bench.BenchResult("a row", "us", 50.0, 60.0, 10.0, 1, 1)
    met = bench.BenchResult("another", "us", 5.0, 6.0, 10.0, 1, 1)
    monkeypatch.setitem(bench.BENCHES, "fake", lambda quick: [missed, met])
    assert missed.ok is False and met.ok is True
    assert bench.main(only=["fake"]) == 0
    assert bench.main(only=["fake"], check=True) == 1
    assert "missed their targets" in capsys.readouterr().out
    monkeypatch.setitem(bench.BENCHES, "fake", lambda quick: [met])
    assert bench.main(only=["fake"], check=True) == 0


def test_replay_of_a_short_file_says_it_is_not_an_mcap(tmp_path: Path) -> None:
    path = tmp_path / "short.mcap"
    path.write_bytes(bytes(range(100)))
    p = _hil("replay", str(path))
    assert p.returncode == 2 and "not an MCAP file" in p.stderr and "older bridge" not in p.stderr
