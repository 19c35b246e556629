"""Figures of a run, as PNG files beside its log."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure  # drawn on its own Agg canvas: no global backend

from rrsea_bench.analysis.analyses import Analysis, params_from_log
from rrsea_bench.analysis.metrics import DEG, port_energy_trace
from rrsea_bench.log import folder as runfolder
from rrsea_bench.log.reader import RunLog
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.spring import SpringModel

Plotter = Callable[[RunLog, Analysis, Path], list[Path]]
_NOTE_BOX = {"facecolor": "white", "alpha": 0.8, "edgecolor": "0.8"}   # a figure's numbers, boxed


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

    fig = Figure(figsize=(7.5, 7))
    ax, ax_err = fig.subplots(2, 1, sharex=True,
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
            bbox=_NOTE_BOX)
    err = tau - model.torque_nm(beta)
    ax_err.plot(beta[::step] / DEG, err[::step], ".", ms=2, color="tab:red", alpha=0.5)
    ax_err.axhline(0.0, color="k", lw=0.8)
    ax_err.set_xlabel("deflection β (°)")
    ax_err.set_ylabel("sensor − model (N·m)")
    ax_err.grid(alpha=0.3)
    return [save_figure(fig, out_dir / "torque_deflection.png")]




def phase_deg(h: np.ndarray) -> np.ndarray:
    """Phase in (−270°, 90°]: unwrapping a noisy estimate past a resonance runs away."""
    return 90.0 - np.mod(90.0 - np.degrees(np.angle(h)), 360.0)


def save_figure(fig: Figure, path: Path, dpi: int = 120, layout: bool = True) -> Path:
    """`fig` as `path`, laid out tight unless the figure was laid out already (`layout=False`).
    Raises OutputError (log/folder.py's rules: nothing written over that is not derived)."""
    if layout:
        fig.tight_layout()
    return runfolder.save_figure(fig, path, "--out", dpi)


def bode(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    """Magnitude and phase per torque level, coherent and excited frequencies only."""
    fig = Figure(figsize=(7.5, 7))
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    for name, f, h in analysis.responses_of(log):
        g0 = analysis.metrics.get(f"low_frequency_gain_{name}", 1.0)
        bw = analysis.metrics.get(f"bandwidth_{name}_hz", float("nan"))
        line, = ax_m.semilogx(f, 20 * np.log10(np.abs(h) / g0),
                              label=f"{name} torque: −3 dB at {bw:.1f} Hz")
        ax_p.semilogx(f, phase_deg(h), color=line.get_color())
        if np.isfinite(bw):
            ax_m.axvline(bw, color=line.get_color(), ls=":", lw=1)
    ax_m.axhline(-3.0, color="k", lw=0.8, ls="--")
    ax_m.set_ylabel("|H| / G0 (dB)")
    ax_m.set_title(_title(log))
    ax_m.legend()
    ax_m.grid(alpha=0.3, which="both")
    ax_p.set_ylabel("phase (°)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_p.grid(alpha=0.3, which="both")
    return [save_figure(fig, out_dir / "bode.png")]


def output_impedance(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    """|Z| and its phase at each tone, the coherent ones filled; the floor, the peak and the
    inertia and damping felt."""
    from rrsea_bench.analysis.impedance import output_response

    r = output_response(log)
    fig = Figure(figsize=(7.5, 6.5))
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    for keep, style in ((r.coherent, {"color": "tab:blue"}),
                        (~r.coherent, {"markerfacecolor": "none", "color": "tab:gray"})):
        ax_m.loglog(r.frequency_hz[keep], np.abs(r.impedance[keep]), "o", ms=5, **style)
        ax_p.semilogx(r.frequency_hz[keep], np.degrees(np.angle(r.impedance[keep])), "o", ms=5, **style)
    ax_m.loglog(r.frequency_hz, np.abs(r.impedance), "-", color="tab:blue", lw=0.8, alpha=0.5)
    ax_m.set_ylabel("|Z| (N·m·s/rad)")
    ax_p.set_ylabel("phase of Z (°)")
    ax_p.set_xlabel("frequency (Hz): filled, coherence ≥ 0.9")
    ax_p.axhline(90.0, color="k", lw=0.6, ls=":")    # a mass
    ax_p.axhline(-90.0, color="k", lw=0.6, ls=":")   # a spring
    ax_p.grid(alpha=0.3, which="both")
    m = analysis.metrics
    _finish(ax_m, log, f"floor {m['transparency_floor_nms_per_rad']:.3g} N·m·s/rad, "
            f"peak at {m['peak_hz']:.3g} Hz\nfelt below it: J {m['apparent_inertia_kg_m2']:.3g} kg·m², "
            f"B {m['apparent_damping_nms_per_rad']:.3g} N·m·s/rad", legend="")
    return [save_figure(fig, out_dir / "output_impedance.png")]


def time_traces(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    """Desired, spring-estimated and sensor torque, the error, and the angles over the run."""
    s = log.samples
    t = s.t_s.to_numpy()
    fig = Figure(figsize=(8, 8))
    ax, ax_e, ax_a = fig.subplots(3, 1, sharex=True,
                               gridspec_kw={"height_ratios": [3, 1.4, 1.4]})
    desired = s.tau_desired_nm.to_numpy()
    if np.isfinite(desired).any():
        ax.plot(t, desired, "k--", lw=1.2, label="desired τ_d")
    ax.plot(t, s.tau_model_nm, lw=1.0, label="spring estimate τ_e(β)")
    ax.plot(t, s.tau_sensor_nm, lw=0.8, alpha=0.8, label="torque sensor")
    ax.set_ylabel("torque (N·m)")
    ax.set_title(_title(log))
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    reference = np.nan_to_num(desired, nan=0.0)
    ax_e.plot(t, s.tau_model_nm - reference, lw=0.8, label="spring estimate − desired")
    ax_e.plot(t, s.tau_sensor_nm - reference, lw=0.8, alpha=0.7, label="sensor − desired")
    ax_e.set_ylabel("error (N·m)")
    ax_e.legend(loc="upper right", fontsize=8)
    ax_e.grid(alpha=0.3)
    ax_a.plot(t, np.degrees(s.deflection_rad), lw=0.9, label="deflection β")
    ax_a.plot(t, np.degrees(s.outer_angle_rad), lw=0.9, label="output q")
    ax_a.set_ylabel("angle (°)")
    ax_a.set_xlabel("time (s)")
    ax_a.legend(loc="upper right", fontsize=8)
    ax_a.grid(alpha=0.3)
    _annotate(ax, analysis)
    return [save_figure(fig, out_dir / "traces.png")]


def port_energy(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    """The passivity observer over the run: the energy put in at the output, against minus what
    the spring has held (below it, the actuator gave out energy of its own)."""
    s = log.samples
    params = params_from_log(log)
    energy, stored = port_energy_trace(s.tau_model_nm, s.outer_angle_rad, s.deflection_rad,
                                       SpringModel.from_params(params.spring))
    t = s.t_s.to_numpy()
    fig = Figure(figsize=(8, 3.6))
    ax = fig.subplots()
    ax.plot(t, energy, lw=1.0, label="energy put in at the output, −∫τ dq")
    ax.plot(t, -stored, "k--", lw=0.9, label="− the most the spring has held")
    margin = passivity_margin_j(log, params)
    if margin is not None:
        ax.plot(t, -stored - margin, ":", color="tab:red", lw=0.9, label="the observer's stop")
    ax.fill_between(t, -stored, energy, where=energy < -stored, color="tab:red", alpha=0.3,
                    label="given out beyond the spring's")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("energy (J)")
    ax.set_title(f"{_title(log)}: passivity (min {analysis.metrics.get('energy_in_min_j', math.nan):.3g} J)")
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)
    return [save_figure(fig, out_dir / "energy.png")]


def passivity_margin_j(log: RunLog, params: ActuatorParams) -> float | None:
    """The margin the run was watched with: a bench file's [limits] on hardware (recorded with
    the run), else the parameter file's [safety]; None where it was not watched."""
    bench = log.config.get("backend_settings", {}).get("bench")
    if isinstance(bench, dict) and isinstance(limits := bench.get("limits"), dict):
        margin = limits.get("passivity_margin_j")
        return float(margin) if isinstance(margin, int | float) and not isinstance(margin, bool) else None
    return params.safety.passivity_margin_j


def traces_and_energy(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    return time_traces(log, analysis, out_dir) + port_energy(log, analysis, out_dir)


def torque_constant(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    """Sensor torque against current at each hold, and the fitted lines up and down."""
    s = log.samples[log.samples.phase >= 1]
    m = analysis.metrics
    n = params_from_log(log).drive.belt_ratio
    i = s.motor_current_a.to_numpy()
    fig = Figure(figsize=(7.5, 5.5))
    ax = fig.subplots()
    ax.plot(i, s.tau_sensor_nm.to_numpy(), ".", ms=2, color="tab:blue", alpha=0.4, label="torque sensor")
    grid = np.linspace(i.min(), i.max(), 50)
    for sign, label, style in ((1.0, "after a step up", "-"), (-1.0, "after a step down", "--")):
        line = n * m["torque_constant_nm_per_a"] * grid - sign * m["friction_nm"] + m["sensor_offset_nm"]
        ax.plot(grid, line, style, color="k", lw=1, label=f"fit, {label}")
    ax.set_xlabel("motor current (A)")
    ax.set_ylabel("torque (N·m)")
    k, ci = m["torque_constant_nm_per_a"], m["torque_constant_ci95_nm_per_a"]
    _finish(ax, log, f"k_t {k:.4f} ± {ci:.4f} N·m/A ({m['torque_constant_ratio']:.3f} × the file's)\n"
            f"friction band ±{m['friction_nm']:.3f} N·m at the plate")
    return [save_figure(fig, out_dir / "torque_current.png")]


def drag(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    """Each hold's torque against its speed, the fitted friction law, and the holds that stuck."""
    from rrsea_bench.analysis.drag import friction_law, held_speeds

    m = analysis.metrics
    held = held_speeds(log, params_from_log(log))
    fig = Figure(figsize=(7.5, 5.5))
    ax = fig.subplots()
    v, tau, steady = held.speed_rad_s, held.torque_nm, held.steady
    ax.plot(v[steady], tau[steady], "o", ms=5, color="tab:blue", label="held speed (slid steadily)")
    if (~steady).any():
        ax.plot(v[~steady], tau[~steady], "x", ms=7, color="tab:red", label="stuck and slipped: not fitted")
    top = float(np.max(np.abs(v)))
    for sign in (1.0, -1.0):
        grid = sign * np.geomspace(1e-3 * top, top, 300)
        line = friction_law(grid, m["coulomb_nm"], m["viscous_nms_per_rad"], m["stribeck_nm"],
                            m["stribeck_velocity_rad_s"]) + m["drag_offset_nm"]
        ax.plot(grid, line, "k-", lw=1, label="fitted law" if sign > 0 else None)
    ax.set_xscale("symlog", linthresh=float(np.min(np.abs(v))))
    ax.set_xlabel("output speed (rad/s)")
    ax.set_ylabel("drive torque at the output (N·m)")
    _finish(ax, log, f"Coulomb {m['coulomb_nm']:.3f} ± {m['coulomb_ci95_nm']:.3f} N·m\n"
            f"viscous {m['viscous_nms_per_rad']:.4f} ± {m['viscous_ci95_nms_per_rad']:.4f} N·m·s/rad\n"
            f"breakaway {m['breakaway_nm']:.3f} ± {m['breakaway_ci95_nm']:.3f} N·m")
    return [save_figure(fig, out_dir / "drag.png")]


def backlash(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    """The belt's stretch against the torque it carries: two flanks a dead band apart."""
    from rrsea_bench.analysis.backlash import stretch_cycles

    m = analysis.metrics
    cycles = stretch_cycles(log, params_from_log(log))
    stretch = np.concatenate([c.stretch_rad for c in cycles]) if cycles else np.empty(0)
    torque = np.concatenate([c.torque_nm for c in cycles]) if cycles else np.empty(0)
    fig = Figure(figsize=(7.5, 5.5))
    ax = fig.subplots()
    step = max(1, stretch.size // 6000)
    centre = np.median(stretch)
    ax.plot(torque[::step], (stretch[::step] - centre) / DEG, ".", ms=2, color="tab:blue", alpha=0.4,
            label="motor angle / belt ratio − inner plate")
    ax.axvspan(-m["exclusion_nm"], m["exclusion_nm"], color="0.9", label="crossing the dead band: not fitted")
    ax.set_xlabel("torque the belt carries, by the sensor (N·m)")
    ax.set_ylabel("belt stage stretch (°, about its median)")
    stiffness = m["belt_stiffness_nm_per_rad"]
    belt = (f"belt stiffness {stiffness:.0f} N·m/rad" if math.isfinite(stiffness)
            else "belt stiffer than the encoders resolve")
    _finish(ax, log, f"backlash {m['backlash_deg']:.3f} ± {m['backlash_ci95_deg']:.3f}°\n{belt}")
    return [save_figure(fig, out_dir / "backlash.png")]


def cogging(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    """The torque against cogging over one period of its harmonic (every pass folded on it),
    and the fitted sine. The inertia's part by a central difference here (the fit corrects its
    backward one): it neither leads nor lags, and the passes each way lie nearly on one another;
    what keeps them apart is when in a tick the current was read, which the interval allows for."""
    from rrsea_bench.analysis.cogging import detrended, passes_of

    m = analysis.metrics
    harmonic, amplitude = m["cogging_cycles_per_rev"], m["cogging_amplitude_nm"]
    phase = m["cogging_phase_rad"]
    fig = Figure(figsize=(7.5, 5.5))
    ax = fig.subplots()
    bins = np.linspace(0.0, 360.0, 49)
    drive = params_from_log(log).drive
    inertia = drive.drive_inertia_kg_m2 / drive.belt_ratio**2
    for k, p in enumerate(passes_of(log, params_from_log(log))):
        folded = np.degrees(np.mod(harmonic * p.angle_rad, 2.0 * math.pi))
        torque = detrended(p, p.current_torque_nm - inertia * np.gradient(p.speed_rad_s, p.dt_s))
        which = np.digitize(folded, bins) - 1
        means = [float(np.mean(torque[which == b])) if np.any(which == b) else math.nan for b in range(48)]
        direction = "forward" if p.velocity_rad_s > 0 else "back"
        ax.plot(0.5 * (bins[1:] + bins[:-1]), means, ".-", lw=0.8, ms=3, label=f"pass {k + 1} ({direction})")
    grid = np.linspace(0.0, 2.0 * math.pi, 200)
    ax.plot(np.degrees(grid), amplitude * np.sin(grid + phase), "k-", lw=1.5, label="fitted harmonic")
    ax.set_xlabel(f"motor angle × {harmonic:.0f}, mod 360 (°): one cogging period")
    ax.set_ylabel("torque against cogging, friction off (N·m at the motor)")
    ci = m["cogging_amplitude_ci95_nm"]
    _finish(ax, log, f"{harmonic:.1f} per turn, {amplitude:.4f} ± {ci:.4f} N·m\n"
            f"std {m['ripple_std_nm']:.4f} N·m, peak-to-peak {m['ripple_peak_to_peak_nm']:.4f} N·m",
            legend="upper right", note_right=False)
    return [save_figure(fig, out_dir / "cogging.png")]


def thermal(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    """The reported winding temperature and the fitted network's over the run (block by block, as
    the fit compared them), the current under it."""
    from rrsea_bench.analysis.thermal import modelled_temperature

    m = analysis.metrics
    blocks = modelled_temperature(log, params_from_log(log))
    modelled = blocks.modelled(m["winding_to_case_k_per_w"], m["case_to_ambient_k_per_w"],
                               m["winding_capacity_j_per_k"], m["case_capacity_j_per_k"],
                               m["ambient_c"], m["start_c"])
    s = log.samples.iloc[:: max(len(log.samples) // 20000, 1)]   # a line of 20 000 points at most
    fig = Figure(figsize=(7.5, 5.5))
    ax, below = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    ax.plot(blocks.t_s, blocks.temperature_c, ".", ms=2, color="tab:red", alpha=0.5,
            label="the drive's report (block means)")
    ax.plot(blocks.t_s, modelled, "k-", lw=1, label="fitted two-node network")
    ax.set_ylabel("winding (°C)")
    below.plot(s.t_s.to_numpy(), s.motor_current_a.to_numpy(), color="tab:blue", lw=0.8)
    below.set_ylabel("current (A)")
    below.set_xlabel("time (s)")
    below.grid(alpha=0.3)
    _finish(ax, log, f"R_wc {m['winding_to_case_k_per_w']:.3f} ± {m['winding_to_case_ci95_k_per_w']:.2g} K/W,"
            f" R_ca {m['case_to_ambient_k_per_w']:.3f} ± {m['case_to_ambient_ci95_k_per_w']:.2g} K/W\n"
            f"τ {m['tau_winding_s']:.3g} s and {m['tau_case_s']:.3g} s; "
            f"{m['continuous_current_a']:.1f} ± {m['continuous_current_ci95_a']:.2g} A "
            f"({m['continuous_torque_nm']:.1f} N·m) for ever at {m['winding_limit_c']:g} °C")
    return [save_figure(fig, out_dir / "thermal.png")]


def _finish(ax: Any, log: RunLog, note: str, *, legend: str = "upper left", note_right: bool = True) -> None:
    """A characterisation figure's title, grid and legend (none: ""), and its figures in a box at
    the bottom."""
    ax.set_title(_title(log))
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(loc=legend, fontsize=8 if legend != "upper left" else None)
    ax.text(0.98 if note_right else 0.02, 0.04, note, transform=ax.transAxes,
            ha="right" if note_right else "left", va="bottom", fontsize=9, bbox=_NOTE_BOX)


def _annotate(ax: Any, analysis: Analysis) -> None:
    keys = [k for k in analysis.metrics if "rms" in k or "recovery" in k or "overshoot" in k][:4]
    text = "\n".join(f"{k} = {analysis.metrics[k]:.3g}" for k in keys)
    if text:
        ax.text(0.01, 0.03, text, transform=ax.transAxes, fontsize=8, va="bottom",
                bbox=_NOTE_BOX)


PLOTS: dict[str, Plotter] = {"quasi_static": quasi_static, "frequency_response": bode,
                             "tracking": time_traces, "steps": time_traces,
                             "collision": traces_and_energy, "interaction": traces_and_energy,
                             "torque_constant": torque_constant, "drag": drag,
                             "output_impedance": output_impedance,
                             "backlash": backlash, "cogging": cogging, "thermal": thermal}


def plot_run(log: RunLog, analysis: Analysis, out_dir: Path) -> list[Path]:
    plotter = PLOTS.get(analysis.analysis)
    return plotter(log, analysis, out_dir) if plotter else []
