"""A run's live dashboard, streamed by the recorder's writer process (where it goes:
viz/viewer.py).

The writer gets every batch of samples anyway; streaming from there keeps Rerun (its import,
its encoding, its threads) out of the control loop's process (`--rerun save` cost
the loop half its speed when it shared the loop's interpreter). Rerun is imported on the
writer before it says it is ready, so a run does not share the CPU with that import.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

from rrsea_bench.model.params import SpringParams
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.viz.viewer import Viewer

# What has come in is sent at most this often: Rerun's cost is per call (a block of 100 samples
# costs about as much as one of 4000), and a person sees no difference at 20 Hz.
LIVE_PERIOD_S = 0.05

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LiveSpec:
    """What the recorder's writer process needs to stream a run's dashboard (picklable)."""

    mode: str
    target: str    # Viewer.target
    analysis: str
    spring: SpringParams

    @classmethod
    def of(cls, viewer: Viewer, analysis: str, spring: SpringParams) -> LiveSpec:
        return cls(viewer.mode, viewer.target, analysis, spring)

    def follower(self) -> tuple[str, LiveSpec]:
        """The recorder's `follower` argument: this module's LiveStream, made from this spec."""
        return f"{__name__}:LiveStream", self


class LiveStream:
    """A run's dashboard in the recorder's writer process: made (Rerun imported, the stream
    opened) before the writer says it is ready; then `add` only queues a batch, and a thread
    of its own sends whatever has come in, every LIVE_PERIOD_S at most."""

    def __init__(self, spec: LiveSpec) -> None:
        import rerun as rr

        from rrsea_bench.viz.dashboard import Dashboard, attach

        self._rec = rr.RecordingStream("rrsea_bench")
        attach(self._rec, spec.mode, spec.target)
        self._dashboard = Dashboard(self._rec, spec.analysis, SpringModel.from_params(spec.spring))
        self._queue: queue.SimpleQueue[tuple[str, Any] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._stream, name="rrsea-dashboard", daemon=True)
        self._thread.start()

    def add(self, rows: list[tuple[Any, ...]]) -> None:
        self._queue.put(("rows", rows))

    def finish(self, payload: tuple[dict[str, float], str, list[tuple[str, Any, Any]]]) -> None:
        """The analysis of the finished run: metrics, outcome, frequency responses."""
        self._queue.put(("finish", payload))

    def close(self, timeout_s: float = 30.0) -> None:
        """Send what is left and close the stream (the .rrd file is complete after this)."""
        self._queue.put(None)
        self._thread.join(timeout_s)
        with contextlib.suppress(Exception):
            self._rec.flush()
            self._rec.disconnect()

    def _stream(self) -> None:
        # A failing dashboard must never stop the log: it says so once and stops taking samples.
        try:
            done = False
            while not done:
                items = [self._queue.get()]
                while True:  # everything that came in meanwhile, as one block
                    try:
                        items.append(self._queue.get_nowait())
                    except queue.Empty:
                        break
                rows = [row for item in items if item is not None and item[0] == "rows" for row in item[1]]
                if rows:
                    self._dashboard.add(rows)
                for item in items:
                    if item is not None and item[0] == "finish":
                        self._dashboard.finish(*item[1])
                done = None in items
                if not done:
                    time.sleep(LIVE_PERIOD_S)
        except Exception as e:
            log.warning("dashboard stopped (%s: %s); the log goes on", type(e).__name__, e)
            while self._queue.get() is not None:  # let close() return
                pass
