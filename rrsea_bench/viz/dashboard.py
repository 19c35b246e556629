"""Rerun dashboards: live during a run (fed by `live.LiveStream`), or from a recorded run.

Samples go out in blocks with `send_columns`; a blueprint per analysis lays the views out.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rrsea_bench.analysis.metrics import DEG
from rrsea_bench.log.schema import STATE_FIELD_NAMES
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.viz.viewer import Viewer, start_viewer

COLUMN = {name: i for i, name in enumerate(STATE_FIELD_NAMES)}
TIMELINE = "time"
# entity → (field, scale to the unit in its name)
SERIES: dict[str, tuple[str, float]] = {
    "/torque/desired": ("tau_desired_nm", 1.0),
    "/torque/spring_estimate": ("tau_model_nm", 1.0),
    "/torque/sensor": ("tau_sensor_nm", 1.0),
    "/deflection/deg": ("deflection_rad", 1.0 / DEG),
    "/output/angle_deg": ("outer_angle_rad", 1.0 / DEG),
    "/motor/velocity_rad_s": ("motor_velocity_rad_s", 1.0),
    "/motor/current_a": ("motor_current_a", 1.0),
    "/motor/current_command_a": ("current_command_a", 1.0),
    "/protocol/phase": ("phase", 1.0),
}


def blueprint(analysis: str) -> rrb.Blueprint:
    """The layout for one kind of run: time series on the left, the analysis view beside."""
    all_time = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                    end=rrb.TimeRangeBoundary.cursor_relative())
    series = rrb.Vertical(
        rrb.TimeSeriesView(origin="/torque", name="torque: desired, spring estimate, sensor (N·m)"),
        rrb.TimeSeriesView(origin="/deflection", name="deflection β (°)"),
        rrb.Horizontal(rrb.TimeSeriesView(origin="/motor", name="motor: velocity, current"),
                       rrb.TimeSeriesView(origin="/protocol", name="protocol phase")),
    )
    side: list[rrb.View] = [rrb.Spatial2DView(origin="/torque_deflection",
                                              name="torque (N·m) vs deflection (°)", time_ranges=all_time)]
    if analysis == "frequency_response":
        side.insert(0, rrb.Spatial2DView(origin="/frequency_response",
                                         name="|H|/G0 (dB) vs log10 frequency (Hz)"))
    side.append(rrb.TextDocumentView(origin="/metrics", name="metrics"))
    return rrb.Blueprint(rrb.Horizontal(series, rrb.Vertical(*side), column_shares=[3, 2]),
                         collapse_panels=True)


def open_viewer(rec: rr.RecordingStream, mode: str, path: Path | None = None) -> Viewer:
    """Attach a recording to a file, a served web viewer on 127.0.0.1, or a native viewer."""
    viewer = start_viewer(mode, path)
    attach(rec, viewer.mode, viewer.target)
    return viewer


def attach(rec: rr.RecordingStream, mode: str, target: str) -> None:
    """Send a recording where `start_viewer` said (in whichever process streams it)."""
    if mode == "save":
        rec.save(target)
    elif mode == "spawn":
        rec.spawn()
    else:
        rec.connect_grpc(target)


class Dashboard:
    """Sends a run to Rerun in blocks; `finish` adds the analysis when the run is over."""

    def __init__(self, rec: rr.RecordingStream, analysis: str, model: SpringModel) -> None:
        self.rec = rec
        self.analysis = analysis
        self.samples = 0
        rec.send_blueprint(blueprint(analysis))
        for entity in SERIES:
            rec.log(entity, rr.SeriesLines(names=entity.rsplit("/", 1)[-1]), static=True)
        lo, hi = model.deflection_limits_rad()
        beta = np.linspace(lo, hi, 300)
        rec.log("/torque_deflection/model", rr.LineStrips2D([np.column_stack(
            [beta / DEG, -model.torque_nm(beta)])], colors=[(40, 40, 40)]), static=True)

    def add(self, rows: list[tuple[Any, ...]]) -> None:
        """One block of samples (tuples in STATE_FIELD_NAMES order)."""
        a = np.asarray(rows, dtype=float)
        index = [rr.TimeColumn(TIMELINE, duration=a[:, COLUMN["t_s"]])]
        for entity, (name, scale) in SERIES.items():
            self.rec.send_columns(entity, indexes=index,
                                  columns=rr.Scalars.columns(scalars=a[:, COLUMN[name]] * scale))
        # Torque points, y flipped: Rerun's 2D views grow downwards.
        points = np.column_stack([a[:, COLUMN["deflection_rad"]] / DEG, -a[:, COLUMN["tau_sensor_nm"]]])
        self.rec.send_columns("/torque_deflection/measured", indexes=index,
                              columns=rr.Points2D.columns(positions=points, radii=np.full(len(a), 0.08)))
        self.samples += len(a)

    def finish(self, metrics: dict[str, float], outcome: str,
               responses: list[tuple[str, np.ndarray, np.ndarray]] | None = None) -> None:
        """The metrics table, and for a chirp the frequency response (|H|/G0 against log f) on
        its coherent, excited frequencies."""
        lines = [f"**{outcome}**", "", "| metric | value |", "|---|---|"]
        lines += [f"| {k} | {v:.4g} |" if isinstance(v, float) and math.isfinite(v) else f"| {k} | {v} |"
                  for k, v in metrics.items()]
        self.rec.log("/metrics", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)
        for name, f, h in responses or []:
            if f.size < 3:
                continue
            db = 20 * np.log10(np.abs(h) / np.mean(np.abs(h[:3])))
            strip = np.column_stack([np.log10(f), -db])
            self.rec.log(f"/frequency_response/{name}", rr.LineStrips2D([strip]), static=True)
        self.rec.flush()
