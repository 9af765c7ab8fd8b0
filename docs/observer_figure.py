"""Draw the README's figure "The observer on the bus" (docs/observer-on-the-bus.png).

Runs DOSHFTSM through the lockstep HIL stack (``hil sim --lockstep``, scenario 1) on the
``sim`` and ``rig-sim`` profiles with three estimators, and plots n̂1 against the rig's
true n1 from each run's MCAP log:

* the TDs as slow as the DOB (Table 1's R = 25 for both, this project's old default);
* the TDs derived from the sample period (R = 89 at 1 kHz) with the paper's DOB (5);
* the extended state observers (``observer = "eso"``, not the paper's).

Usage: ``python docs/observer_figure.py [OUT.png]`` from the checkout (about a minute).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hil.runlog import read_run

VARIANTS = (
    ("TDs R = 25 (Table 1's) + TANH DOB (5)", "25", "tanh"),
    ("TDs from the period (R = 89) + TANH DOB (5)", "", "tanh"),
    ("extended state observers (not the paper's)", "", "eso"),
)


def _run(profile: str, observer: str, td_r: str, log: Path) -> None:
    from hil.config import profile_path  # the CLI has no --td-R: write a profile

    text = profile_path(profile).read_text()
    if td_r:
        text = text.replace("td_R = 0.0", f"td_R = {td_r}")
    prof = log.with_suffix(".toml")
    prof.write_text(text)
    subprocess.run([sys.executable, "-m", "hil.cli", "sim", "--profile", str(prof),
                    "--lockstep", "--duration", "12", "--observer", observer, "--log",
                    str(log), "--ignore-can-config"], check=True, capture_output=True)


def _series(log: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    data = read_run(log)
    t_run = next(t for t, m in data.channels["/supervisor/state"] if m["state"] == "RUNNING")
    truth = dict(data.channels["/truth/disturbance"])
    rows = [((t - t_run) * 1e-9, m["n1_hat"], truth[t]["n1"])
            for t, m in data.channels["/controller"] if t >= t_run and t in truth]
    a = np.array(rows)
    return a[:, 0], a[:, 1], a[:, 2]


def main(out: Path) -> None:
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True, constrained_layout=True)
    with tempfile.TemporaryDirectory() as tmp:
        for col, profile in enumerate(("sim", "rig-sim")):
            for row, (label, td_r, observer) in enumerate(VARIANTS):
                log = Path(tmp) / f"{profile}-{row}.mcap"
                _run(profile, observer, td_r, log)
                t, n_hat, n = _series(log)
                m = t >= 2.0
                ratio = np.sqrt(np.mean((n_hat[m] - n[m]) ** 2) / np.mean(n[m] ** 2))
                ax = axes[row, col]
                ax.plot(t, n_hat, lw=0.7, label="n̂1 (bus)")
                ax.plot(t, n, lw=1.0, label="n1 (rig's truth)")
                lim = 4 * float(np.max(np.abs(n[m])))
                ax.set_ylim(-lim, lim)
                ax.set_title(f"{profile}: {label}\nRMS(n̂1 − n1)/RMS(n1) after 2 s = "
                             f"{ratio:.2f}", fontsize=9)
                ax.set_ylabel("rad/s²")
                ax.grid(alpha=0.3)
        axes[0, 0].legend(loc="upper right", fontsize=8)
        for ax in axes[-1]:
            ax.set_xlabel("time since RUNNING, s")
    fig.suptitle("DOSHFTSM on the lockstep bus, scenario 1: the angle channel's disturbance"
                 " estimate (y clipped to 4× the true n1)", fontsize=10)
    fig.savefig(out, dpi=110)
    print(out)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name(
        "observer-on-the-bus.png"))
