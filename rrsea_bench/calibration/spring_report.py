"""A spring fit written out: the calibrated parameter file (the fit's report in [calibration]) and,
beside it, the torque-deflection and residual plot."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

import numpy as np

from rrsea_bench.analysis.metrics import DEG
from rrsea_bench.calibration.spring import FitResult, directions, fitted_torque
from rrsea_bench.calibration.spring_data import CalibrationData
from rrsea_bench.config import to_toml
from rrsea_bench.log.folder import save_figure, write_atomic
from rrsea_bench.model.params import ActuatorParams, SpringParams, file_table
from rrsea_bench.model.simulated import same_unit
from rrsea_bench.model.spring import SpringModel


def calibrated_params(result: FitResult, base: ActuatorParams, data: CalibrationData,
                      name: str, unit: str = "") -> dict[str, Any]:
    """A full parameter file: the fitted spring, the fit's report (and the unit's serial),
    the same simulated unit."""
    table = file_table(same_unit(base, result.spring(base.spring)), name, f"fitted from {data.source}")
    table["calibration"] = {
        "source": data.source, "data_sha256": data.sha256,
        "fitted_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "base": base.source, "base_configuration": base.configuration_name, **result.report(),
        **({"unit": unit} if unit else {}),
    }
    return table


def write_calibration(result: FitResult, base: ActuatorParams, data: CalibrationData,
                      out: Path, unit: str = "") -> list[Path]:
    """Write the parameter file (the base file's comments kept) and, beside it, the fit's
    torque–deflection and residual plot.

    The figure is written first and the calibration last, atomically: a fit stopped part way
    (a signal, a full disk) leaves both or neither, so a retry under the same name is not
    refused. Raises OutputError where either cannot be written."""
    out.parent.mkdir(parents=True, exist_ok=True)
    source = Path(base.source) if base.source else None
    comments = source.read_text() if source is not None and source.is_file() else ""
    # A value fixed by a convention is said at the top, where a reader of the file looks first.
    notes = "".join(f"# {name}: {note}\n" for name, note in result.conventions.items())
    text = ("# Written by `rrsea-bench calib fit`; [calibration] says how.\n" + notes
            + to_toml(calibrated_params(result, base, data, out.stem, unit), comments))
    figure = plot_fit(result, base.spring, data, fit_plot_path(out))
    try:
        write_atomic(out, text, "-o")
    except BaseException:
        figure.unlink(missing_ok=True)
        raise
    return [out, figure]


def fit_plot_path(out: Path) -> Path:
    """Where `calib fit -o OUT` puts its plot."""
    return out.with_name(f"{out.stem}_fit.png")


def plot_fit(result: FitResult, nominal: SpringParams, data: CalibrationData, path: Path) -> Path:
    """The fit's torque-deflection curves over the data, and the residuals before and after."""
    from matplotlib.figure import Figure  # its own canvas: no process-wide backend switch

    beta, tau = data.deflection_rad, data.torque_nm
    d = directions(beta).astype(float)
    fitted = fitted_torque(nominal, result.values, beta, d)
    nominal_tau = SpringModel.from_params(nominal).torque_nm(beta)
    step = max(1, beta.size // 5000)
    fig = Figure(figsize=(7.5, 7))
    ax, ax_r = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1.5]})
    order = np.argsort(beta)
    ax.plot(beta[::step] / DEG, tau[::step], ".", ms=2, alpha=0.4, label="torque sensor")
    ax.plot(beta[order] / DEG, nominal_tau[order], "k--", lw=1.2, label="nominal model")
    for sign, style in ((1.0, "-"), (-1.0, ":")):
        curve = fitted_torque(nominal, result.values, beta[order], np.full(beta.size, sign))
        ax.plot(beta[order] / DEG, curve, "tab:red", ls=style, lw=1.2,
                label="fitted, loading" if sign > 0 else "fitted, unloading")
    ax.set_ylabel("torque (N·m)")
    ax.set_title(f"spring fit: RMS {result.rms_before_nm:.3f} → {result.rms_after_nm:.3f} N·m")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax_r.plot(beta[::step] / DEG, (tau - nominal_tau)[::step], ".", ms=2, alpha=0.4, color="0.5",
              label="sensor − nominal")
    ax_r.plot(beta[::step] / DEG, (tau - fitted)[::step], ".", ms=2, color="tab:red",
              label="sensor − fitted")
    ax_r.axhline(0, color="k", lw=0.7)
    ax_r.set_xlabel("deflection β (°)")
    ax_r.set_ylabel("residual (N·m)")
    ax_r.legend(fontsize=8)
    ax_r.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path, "-o", 120)
