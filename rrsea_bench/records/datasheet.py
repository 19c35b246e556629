"""A unit's datasheet from a plan's runs, read from their metrics.json alone:

- `datasheet.json`: every figure of every finished run, with its unit, 95 % half-interval where
  the analysis gives one, what it means, and the run it comes from;
- `calibration.toml`: a parameter file of the unit, the plan's own with what the controller and
  the model use replaced by what was measured (k_t; Coulomb, viscous and Stribeck friction; the
  belt's dead band and stiffness; the cogging harmonic; the winding's thermal network, which the
  safety supervisor's winding limit runs on), the [compensation] the controller's
  feed-forward cancels with `run --compensation`, and a [calibration] table saying so.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from rrsea_bench.config import to_toml
from rrsea_bench.errors import ConfigError
from rrsea_bench.log.folder import write_atomic
from rrsea_bench.measurements import declared
from rrsea_bench.model.params import ActuatorParams, file_table
from rrsea_bench.model.simulated import with_measured_torque_constant
from rrsea_bench.report.summary_page import write_summary_page
from rrsea_bench.sweep.plan import CHECK_STEP, PlanResult
from rrsea_bench.types import Outcome

DATASHEET_SCHEMA = "rrsea-bench.datasheet/1"
DATASHEET_FILE = "datasheet.json"
CALIBRATION_FILE = "calibration.toml"
THERMAL_NETWORK = ("winding_to_case_k_per_w", "case_to_ambient_k_per_w", "winding_capacity_j_per_k",
                   "case_capacity_j_per_k")


def interval_name(metric: str, metrics: dict[str, Any]) -> str | None:
    """The metric holding `metric`'s 95 % half-interval (coulomb_nm → coulomb_ci95_nm), if any."""
    return next((k for k in metrics if "_ci95" in k and k.replace("_ci95", "", 1) == metric), None)


def figures(result: PlanResult) -> dict[str, dict[str, Any]]:
    """`protocol.metric` → value, unit, ci95, meaning, run, of every step that finished (PASS or
    FAIL: a FAIL's figures are measured, only outside their limits)."""
    out: dict[str, dict[str, Any]] = {}
    for step in result.steps:
        if step.outcome not in (Outcome.PASS, Outcome.FAIL) or not step.folder or step.protocol == CHECK_STEP:
            continue   # no run: a bench check keeps its check.json
        payload = json.loads((result.out_dir / step.folder / "metrics.json").read_text())
        metrics, units = payload.get("metrics", {}), payload.get("units", {})
        known = declared(payload.get("analysis", ""), {})
        for name, value in metrics.items():
            if "_ci95" in name:
                continue
            ci = interval_name(name, metrics)
            out[f"{payload.get('protocol', step.protocol)}.{name}"] = {
                "value": value, "unit": units.get(name, ""), "ci95": metrics.get(ci) if ci else None,
                "doc": known[name].doc if name in known else "", "run": step.folder,
                "within_limits": name not in payload.get("checks", {}) or payload["checks"][name]["pass"]}
    return out


def _finite(figs: dict[str, dict[str, Any]], key: str) -> float | None:
    value = figs.get(key, {}).get("value")
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


def measured_params(params: ActuatorParams, figs: dict[str, dict[str, Any]]
                    ) -> tuple[ActuatorParams, dict[str, Any]]:
    """`params` with what the plan measured in the place the model and controller read it, and
    the figures it took (name → value, ci95). A figure its run did not define is not taken."""
    used: dict[str, Any] = {}

    def take(key: str) -> float | None:
        value = _finite(figs, key)
        if value is not None:
            used[key] = {"value": value, "ci95": figs[key].get("ci95"), "run": figs[key]["run"]}
        return value

    if (k := take("torque_constant.torque_constant_nm_per_a")) is not None:
        params = with_measured_torque_constant(params, k)   # the simulated unit stays itself
    friction, belt, drive = params.friction, params.belt, params.drive
    if (coulomb := take("drag.coulomb_nm")) is not None:
        friction = replace(friction, coulomb_nm=max(coulomb, 0.0))
    if (viscous := take("drag.viscous_nms_per_rad")) is not None:
        # The drive's own b_m is the file's: the rest of the measured drag is the chain's.
        own = drive.belt_ratio**2 * drive.motor_damping_nms_per_rad
        friction = replace(friction, viscous_nms_per_rad=max(viscous - own, 0.0))
    stribeck, v_s = take("drag.stribeck_nm"), take("drag.stribeck_velocity_rad_s")
    if stribeck is not None and v_s is not None:
        friction = replace(friction, stribeck_nm=max(stribeck, 0.0), stribeck_velocity_rad_s=v_s)
    if (backlash := take("backlash.backlash_deg")) is not None:
        belt = replace(belt, backlash_deg=max(backlash, 0.0))
    if (stiffness := take("backlash.belt_stiffness_nm_per_rad")) is not None:
        belt = replace(belt, stiffness_nm_per_rad=stiffness)
    amplitude = _finite(figs, "cogging.cogging_amplitude_nm")
    ci = figs.get("cogging.cogging_amplitude_nm", {}).get("ci95")
    if amplitude is not None and isinstance(ci, int | float) and amplitude > ci:   # cogging seen, not noise
        cycles = take("cogging.cogging_cycles_per_rev") or drive.cogging_cycles_per_rev
        drive = replace(drive, cogging_nm=take("cogging.cogging_amplitude_nm") or 0.0,
                        cogging_cycles_per_rev=cycles)
    # What the controller's feed-forward cancels (`run --compensation`): the drag as measured, at
    # the plate (the drive's own b_m with it), and the cogging with its phase against the drive's angle.
    compensation = replace(params.compensation, coulomb_nm=friction.coulomb_nm,
                           viscous_nms_per_rad=viscous if viscous is not None else 0.0,
                           stribeck_nm=friction.stribeck_nm,
                           stribeck_velocity_rad_s=friction.stribeck_velocity_rad_s)
    if drive.cogging_nm and (phase := take("cogging.cogging_phase_rad")) is not None:
        compensation = replace(compensation, cogging_nm=drive.cogging_nm,
                               cogging_cycles_per_rev=drive.cogging_cycles_per_rev, cogging_phase_rad=phase)
    # The winding's network, whole or not at all (its four figures are one fit's), and only where
    # the run determined each to better than ±100 % (a run short against the case's time constant
    # does not).
    thermal = params.thermal
    network = {name: _finite(figs, f"thermal.{name}") for name in THERMAL_NETWORK}
    def determined(name: str) -> bool:
        value, ci = network[name], figs.get(f"thermal.{name}", {}).get("ci95")
        return value is not None and isinstance(ci, int | float) and 0.0 <= ci < value

    if all(determined(name) for name in THERMAL_NETWORK):
        for name in THERMAL_NETWORK:
            take(f"thermal.{name}")   # into [calibration] measured
        thermal = replace(thermal, **{name: float(value or 0.0) for name, value in network.items()})
    return replace(params, drive=drive, friction=friction, belt=belt, compensation=compensation,
                   thermal=thermal), used


def write_datasheet(result: PlanResult, params: ActuatorParams) -> list[Path]:
    """datasheet.json and calibration.toml into the plan's folder, each written whole; neither
    replaces a file already there (a finished plan run again says where they are).

    Raises ConfigError where one exists, OutputError where one cannot be written."""
    out = result.out_dir
    for name in (DATASHEET_FILE, CALIBRATION_FILE):
        if (out / name).exists():
            raise ConfigError(f"{out / name} exists: the plan finished before; its datasheet is there")
    figs = figures(result)
    made = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    calibrated, used = measured_params(params, figs)
    sheet = {"schema": DATASHEET_SCHEMA, "unit": result.unit, "plan": result.plan.name,
             "plan_file": str(result.plan.path), "outcome": result.outcome, "made_utc": made,
             "parameters": params.source or params.name, "figures": figs,
             "steps": [vars(s) for s in result.steps]}
    table = file_table(calibrated, f"{result.unit or 'unit'}-calibration",
                       f"unit {result.unit}: plan {result.plan.name} ({made})")
    table["calibration"] = {"plan": result.plan.name, "unit": result.unit, "folder": str(out),
                            "fitted_utc": made, "base": params.source, "measured": used}
    text = (f"# Written by `rrsea-bench plan {result.plan.name}`: the unit's measured figures in the "
            "places the model and controller read them; [calibration] says which.\n" + to_toml(table))
    sheet_text = json.dumps(sheet, indent=2, allow_nan=False) + "\n"
    written = [write_atomic(out / DATASHEET_FILE, sheet_text, "--out")]
    written.append(write_atomic(out / CALIBRATION_FILE, text, "--out"))
    why = "every step PASSed" if result.outcome == Outcome.PASS else "; ".join(
        f"{Path(s.protocol).stem}: {s.outcome}" + (f" ({s.reason})" if s.reason else "")
        for s in result.steps if s.outcome not in (Outcome.PASS, "n/a"))
    written.append(write_summary_page(datasheet_markdown(result, figs, made), out, verdict=result.outcome,
                                      why=why))
    return written


def datasheet_markdown(result: PlanResult, figs: dict[str, dict[str, Any]], made: str) -> str:
    """The datasheet as a person reads it: every figure with its interval, unit and run."""
    def cell(text: Any) -> str:
        return str(text).replace("|", "\\|").replace("\n", " ")

    lines = [f"# Datasheet of unit {cell(result.unit or '(none given)')}", "",
             f"Plan `{cell(result.plan.name)}` ({cell(result.plan.description)}), made {made} UTC, "
             f"from the runs in this folder.", "",
             "| figure | value | ± 95 % | unit | meaning | run |", "|---|---|---|---|---|---|"]
    for name, f in figs.items():
        value = f["value"]
        shown = f"{value:.4g}" if isinstance(value, int | float) and math.isfinite(value) else "—"
        ci = f["ci95"]
        ci_shown = f"{ci:.2g}" if isinstance(ci, int | float) and math.isfinite(ci) else ""
        flag = "" if f["within_limits"] else " FAIL:"
        lines.append(f"| {cell(name)} |{flag} {shown} | {ci_shown} | {cell(f['unit'])} | {cell(f['doc'])} | "
                     f"[{cell(f['run'])}]({f['run']}/metrics.json) |")
    lines += ["", "## Steps", "", "| step | outcome | why |", "|---|---|---|"]
    for step in result.steps:
        where = f"[{cell(Path(step.protocol).stem)}]({step.folder}/metrics.json)" if step.folder else cell(
            Path(step.protocol).stem)
        lines.append(f"| {where} | {cell(step.outcome)} | {cell(step.reason)} |")
    return "\n".join(lines) + "\n"
