"""Figures of a run, as PNG files beside its log."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt
import numpy as np

from rrsea_bench.analysis import Analysis, params_from_log
from rrsea_bench.metrics import DEG
from rrsea_bench.model import SpringModel
from rrsea_bench.runlog import RunLog

Plotter = Callable[[RunLog, Analysis, Path], list[Path]]


def _title(log: RunLog) -> str:
    run = log.metadata.get("run", {})
    return f"{run.get('protocol', '?')} · {run.get('configuration', '?')} · {run.get('backend', '?')}"


def quasi_static(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    """Torque against deflection: measured points, the nominal model, and the error."""
    s = log.samples[log.samples.phase >= 1]
    beta = s.deflection_rad.to_numpy()
    tau = s.tau_sensor_nm.to_numpy()
    model = SpringModel.from_params(params_from_log(log).spring)
    grid = np.linspace(beta.min(), beta.max(), 400)
    step = max(1, beta.size // 4000)
    m = analysis.metrics

    fig, (ax, ax_err) = plt.subplots(2, 1, figsize=(7.5, 7), sharex=True,
                                     gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(beta[::step] / DEG, tau[::step], ".", ms=2, color="tab:blue", alpha=0.5,
            label="torque sensor")
    ax.plot(grid / DEG, model.torque_nm(grid), "k--", lw=1.5, label="nominal model τ_e(β)")
    ax.set_ylabel("torque (N·m)")
    ax.set_title(_title(log))
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    ax.text(0.98, 0.04, f"RMS error {m['rms_error_nm']:.3f} N·m ({m['rms_error_pct_peak']:.1f} % of peak)\n"
            f"stiffness {m['stiffness_min_nm_per_deg']:.3f}–{m['stiffness_max_nm_per_deg']:.3f} N·m/°",
            transform=ax.transAxes, ha="right", va="bottom", fontsize=9,
            bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "0.8"})
    err = tau - model.torque_nm(beta)
    ax_err.plot(beta[::step] / DEG, err[::step], ".", ms=2, color="tab:red", alpha=0.5)
    ax_err.axhline(0.0, color="k", lw=0.8)
    ax_err.set_xlabel("deflection β (°)")
    ax_err.set_ylabel("sensor − model (N·m)")
    ax_err.grid(alpha=0.3)
    fig.tight_layout()
    path = out_dir / "torque_deflection.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


PLOTS: dict[str, Plotter] = {"quasi_static": quasi_static}


def plot_run(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    plotter = PLOTS.get(analysis.analysis)
    return plotter(log, analysis, out_dir) if plotter else []
