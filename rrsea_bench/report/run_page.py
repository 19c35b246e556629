"""report.html of one run, made from its log (and its metrics.json, attached to the log or beside
it): the verdict and why, the record, every metric with its unit and limits, the loop's timing,
the configuration, and the run's traces as interactive charts."""

from __future__ import annotations

import base64
import json
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rrsea_bench.errors import DataError
from rrsea_bench.log.folder import write_atomic
from rrsea_bench.log.reader import RunLog
from rrsea_bench.report.page import Chart, Page, Series, cell, esc, number, record_table, table, time_chart

REPORT_NAME = "report.html"
DEG = 180.0 / math.pi
# The run's figures the page's own charts already draw (the torque and angle traces): not inlined.
DRAWN_HERE = frozenset({"traces.png"})


def run_page(log: RunLog, payload: dict[str, Any], figures: Sequence[Path] = ()) -> str:
    """The page of a run: `payload` is its metrics.json, `figures` the PNGs to carry inline.
    Raises DataError for a log whose samples are not of the shape rrsea-bench writes."""
    run = log.metadata.get("run", {})
    logged = {k: v for k, v in log.metadata.get("record", {}).items() if v}
    record = {**(payload.get("record") or {}), **logged}
    protocol = payload.get("protocol") or run.get("protocol") or "run"
    outcome = str(payload.get("outcome") or "unjudged")
    page = Page(f"{protocol} · {run.get('configuration', '?')} · {run.get('backend', '?')}",
                f"unit {record.get('unit') or '(none given)'} · started {run.get('started_utc', '?')} UTC")
    page.add(None, _verdict(outcome, payload, log))
    page.add("Record", record_table([
        *((k, record.get(k)) for k in ("unit", "operator", "station", "note")),
        ("started (UTC)", run.get("started_utc")),
        ("backend", run.get("backend")), ("configuration", run.get("configuration")),
        ("parameters", run.get("parameters_file")), ("seed", run.get("seed")),
        ("samples", f"{len(log.samples)} ({_duration(log)})"),
        ("rrsea-bench", run.get("version")), ("commit", run.get("git_commit")), ("log", log.path.name)]))
    page.add("Metrics", _metrics_table(payload))
    page.add("Loop timing", _timing(log, payload))
    page.add("Traces", "".join(page.chart(c) for c in _charts(log)))
    if any(p.name not in DRAWN_HERE for p in figures):
        page.add("Figures", "".join(
            f'<figure><figcaption>{esc(p.name)}</figcaption><img class="figure" alt="{esc(p.stem)}" '
            f'src="data:image/png;base64,{base64.b64encode(p.read_bytes()).decode("ascii")}"></figure>'
            for p in figures if p.suffix == ".png" and p.name not in DRAWN_HERE and p.is_file()))
    page.add("Configuration", _configuration(log))
    events = [e for e in log.events if e.get("kind") not in ("phase",)]
    if events:
        page.add("Events", table(["time (s)", "event", "details"], (
            [cell(number(e.get("t_s")), num=True), cell(e.get("kind", "")),
             cell(", ".join(f"{k}={v}" for k, v in e.items() if k not in ("kind", "t_s")))] for e in events)))
    return page.html(f"rrsea-bench {esc(run.get('version', ''))} · made from {esc(log.path.name)}")


def write_run_report(out_dir: Path, log: RunLog, payload: dict[str, Any], figures: Sequence[Path] = (),
                     path: Path | None = None) -> Path:
    """report.html into the run folder (or `path`), written whole or not at all; OutputError
    (log/folder.py's rules: nothing is written over that a run does not make)."""
    target = path or out_dir / REPORT_NAME
    write_atomic(target, run_page(log, payload, figures))
    return target


def payload_of(log: RunLog) -> dict[str, Any] | None:
    """The run's metrics.json: attached to its log, else beside it; None where neither is."""
    recorded = log.recorded_metrics()
    if recorded is not None:
        return recorded
    beside = log.path.with_name("metrics.json")
    if log.path.name == "run.mcap" and beside.is_file():
        try:
            payload = json.loads(beside.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise DataError(f"{beside}: not JSON ({e})") from e
        return payload if isinstance(payload, dict) else None
    return None


def _verdict(outcome: str, payload: dict[str, Any], log: RunLog) -> str:
    failures = payload.get("failures") or ([payload["reason"]] if payload.get("reason") else [])
    why = ("every check within its limits" if outcome == "PASS" and not failures
           else "; ".join(str(f) for f in failures) or f"ended: {log.end_reason or 'no end event'}")
    damage = log.warning()
    # A log read past damage no longer backs the verdict recorded at the run's end (the catalogue
    # indexes it unjudged): the page shows that verdict as the run's, not the page's.
    badge = "unjudged" if damage else outcome
    said = f"{outcome} as recorded" if damage else outcome
    return (f'<p class="why"><span class="verdict {esc(badge)}" id="verdict">{esc(said)}</span>'
            f'<span id="why">{esc(why)}</span></p>'
            + (f'<p class="note">{esc(damage)}; the samples shown are those left</p>' if damage else ""))


def _metrics_table(payload: dict[str, Any]) -> str:
    metrics = payload.get("metrics") or {}
    units = payload.get("units") or {}
    checks = payload.get("checks") or {}
    not_finite = payload.get("not_finite") or {}
    rows, classes = [], []
    for name in [*metrics, *(n for n in checks if n not in metrics)]:
        value = metrics.get(name, (checks.get(name) or {}).get("value"))
        check = checks.get(name) or {}
        limits = " and ".join(b for b in (f"≥ {check['min']:g}" if check.get("min") is not None else "",
                                          f"≤ {check['max']:g}" if check.get("max") is not None else "") if b)
        verdict = "" if "pass" not in check else ("pass" if check["pass"] else "FAIL")
        shown = number(value) if isinstance(value, int | float) else "—"
        rows.append([cell(name, key=name), cell(shown, num=True, value=value if isinstance(value, int | float)
                                                else None),
                     cell(units.get(name, "")), cell(limits), cell(verdict),
                     cell(not_finite.get(name, ""))])
        classes.append("failed" if verdict == "FAIL" else "")
    if not rows:
        return '<p class="note">no metrics: the run was not analysed (see why above)</p>'
    return table(["metric", "value", "unit", "limits", "verdict", "note"], rows, "metrics", classes)


def _timing(log: RunLog, payload: dict[str, Any]) -> str:
    """The recorded lateness and work time of every tick, summarised, beside the run's figures."""
    s = log.samples
    rows = []
    for column, what in (("lateness_s", "lateness of a tick against its deadline"),
                         ("busy_s", "work from a tick's start to its command")):
        if column in s and s[column].notna().any():
            us = s[column].to_numpy(dtype=float) * 1e6
            us = us[np.isfinite(us)]
            rows.append([cell(what), cell(number(float(np.median(us))), num=True),
                         cell(number(float(np.percentile(us, 99))), num=True),
                         cell(number(float(us.max())), num=True)])
    timing = {k: v for k, v in (payload.get("timing") or {}).items()}
    timing.update({k.removeprefix("timing."): v for k, v in (payload.get("metrics") or {}).items()
                   if k.startswith("timing.")})
    end = log.event("end") or {}
    extra = record_table([("ticks", end.get("ticks")), ("skipped ticks", end.get("skipped_ticks")),
                          ("dropped samples", end.get("dropped_samples")),
                          *((k, number(v) if isinstance(v, int | float) else v) for k, v in timing.items())])
    head = ["", "median (µs)", "99th percentile (µs)", "largest (µs)"]
    simulated = ('<p class="note">simulated: the loop ran on no clock, so no tick was late</p>'
                 if log.config.get("realtime") is False else "")
    return simulated + (table(head, rows, "timing") if rows else "") + extra


def _charts(log: RunLog) -> list[Chart]:
    s = log.samples
    if not len(s):
        return []
    t = s["t_s"].to_numpy(dtype=float)
    desired = s["tau_desired_nm"].to_numpy(dtype=float)
    torque = ([Series("desired τ_d", desired, dash=(5.0, 3.0), colour="#000000")]
              if np.isfinite(desired).any() else [])
    torque += [Series("spring estimate τ_e(β)", s["tau_model_nm"].to_numpy(dtype=float)),
               Series("torque sensor", s["tau_sensor_nm"].to_numpy(dtype=float))]
    charts = [time_chart("torque", "Torque", "time (s)", "torque (N·m)", t, torque),
              time_chart("angles", "Angles", "time (s)", "angle (°)", t, [
                  Series("deflection β", s["deflection_rad"].to_numpy(dtype=float) * DEG),
                  Series("output q", s["outer_angle_rad"].to_numpy(dtype=float) * DEG)]),
              time_chart("current", "Motor current", "time (s)", "current (A)", t, [
                  Series("measured", s["motor_current_a"].to_numpy(dtype=float)),
                  Series("commanded", s["current_command_a"].to_numpy(dtype=float), dash=(4.0, 2.0))])]
    sensor = s["tau_sensor_nm"].to_numpy(dtype=float)
    loop_tau = sensor if np.isfinite(sensor).any() else s["tau_model_nm"].to_numpy(dtype=float)
    beta = s["deflection_rad"].to_numpy(dtype=float) * DEG
    step = max(1, len(beta) // 6000)   # an x–y cloud: every step-th sample (stated on the chart)
    loop = Chart("loop", "Torque against deflection", "deflection β (°)", "torque (N·m)", beta[::step],
                 [Series("torque sensor" if loop_tau is sensor else "spring estimate", loop_tau[::step],
                         style="points")], kind="xy", samples=len(beta),
                 note=f"every {step}th sample" if step > 1 else "", tall=True)
    charts.append(loop)
    charts += _bode(log)
    return charts


def _bode(log: RunLog) -> list[Chart]:
    """A chirp run's response per torque level: magnitude and phase over the excited band, and
    the coherence with the threshold below which a frequency is not believed."""
    if log.config.get("protocol", {}).get("analysis") != "frequency_response":
        return []
    from rrsea_bench.analysis.analyses import chirp_responses, params_from_log
    from rrsea_bench.analysis.metrics import MIN_COHERENCE
    from rrsea_bench.analysis.plots import phase_deg

    try:
        exc = log.config["excitation"]
        responses = chirp_responses(log, params_from_log(log))
    except (DataError, KeyError, ValueError):
        return []
    charts = []
    for name, f, h, coh in responses:
        band = (f >= exc["exact_f0_hz"]) & (f <= exc["exact_f1_hz"]) & np.isfinite(h)
        f, h, coh = f[band], h[band], coh[band]
        coherent = coh >= MIN_COHERENCE
        mag = 20 * np.log10(np.abs(h))
        charts.append(Chart(f"bode-{name}", f"Frequency response, {name} torque", "frequency (Hz)",
                            "|H| (dB) · phase (°/10)", f,
                            [Series("|H| coherent (dB)", np.where(coherent, mag, np.nan)),
                             Series("|H| below the coherence threshold (dB)", np.where(coherent, np.nan, mag),
                                    style="points", colour="#aaaaaa"),
                             Series("phase (°/10)", phase_deg(h) / 10.0, colour="#2ca02c")],
                            log_x=True, samples=len(f), note="coherent: γ² ≥ " + f"{MIN_COHERENCE:g}"))
        charts.append(Chart(f"coherence-{name}", f"Coherence, {name} torque", "frequency (Hz)", "γ²", f,
                            [Series("γ²", coh), Series("threshold", np.full(f.size, MIN_COHERENCE),
                                                       dash=(4.0, 3.0), colour="#d62728")], log_x=True,
                            samples=len(f)))
    return charts


def _configuration(log: RunLog) -> str:
    protocol = next(((n, d) for n, d in log.attachments.items() if n.startswith("protocol/")), None)
    parts = []
    if protocol is not None:
        try:
            text = protocol[1].decode("utf-8")
            tomllib.loads(text)
        except (UnicodeDecodeError, tomllib.TOMLDecodeError):
            text = "(not UTF-8 TOML)"
        parts.append(f"<details open><summary>protocol file {esc(protocol[0])}</summary>"
                     f"<pre>{esc(text)}</pre></details>")
    parameters = log.metadata.get("parameters", {})
    if parameters:
        parts.append("<details><summary>parameters as the run used them</summary>"
                     + table(["parameter", "value"],
                             ([cell(k), cell(v)] for k, v in sorted(parameters.items())))
                     + "</details>")
    return "".join(parts) or '<p class="note">the log holds no configuration</p>'


def _duration(log: RunLog) -> str:
    t = log.samples["t_s"]
    return f"{float(t.iloc[-1]) - float(t.iloc[0]):.3g} s" if len(t) else "none"
