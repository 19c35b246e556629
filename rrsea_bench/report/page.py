"""The parts every report page is made of: the page itself (its style and chart script inline,
a Content-Security-Policy that lets nothing be fetched), tables, and interactive charts whose
data rides in the page as float32 arrays.

Self-contained by design: a page is mailed, put on a shared drive, opened years later; one file
that needs nothing beside it is what survives that. The chart script (assets/charts.js) is ours
and a few kilobytes: a charting library's bundle (plotly's smallest is 1.1 MB) would be most of
every run page's weight, and a time-series library (uPlot) cannot draw a torque–deflection loop,
whose x runs back and forth.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

MAX_BUCKETS = 1500   # a long trace is drawn from each bucket's min and max: ≤ 2 points a trace a bucket
CSP = ("default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; img-src data:; "
       "connect-src 'none'; form-action 'none'; base-uri 'none'")


def esc(text: Any) -> str:
    return html.escape(str(text), quote=True)


def number(value: float | None, digits: int = 4) -> str:
    """A value as the page shows it: 4 significant digits, "—" where there is none."""
    if value is None or not math.isfinite(value):
        return "—"
    if value == int(value) and abs(value) < 1e9:
        return str(int(value))
    return f"{value:.{digits}g}"


@dataclass
class Series:
    label: str
    y: np.ndarray
    style: str = "line"   # or "points"
    colour: str | None = None
    dash: tuple[float, ...] = ()


@dataclass
class Chart:
    """One interactive chart: a shared x and its series (a time axis, or x–y: `kind="xy"`)."""

    key: str                       # unique in the page: the element's data-chart and data block
    title: str
    x_label: str
    y_label: str
    x: np.ndarray
    series: list[Series]
    kind: str = "time"             # "time": x ascends, hover by x; "xy": any order, hover on screen
    log_x: bool = False
    samples: int = 0               # how many the log held; len(x) when not decimated
    note: str = ""
    tall: bool = False

    def spec(self) -> dict[str, Any]:
        return {"title": self.title, "x_label": self.x_label, "y_label": self.y_label, "kind": self.kind,
                "log_x": self.log_x, "x": _b64(self.x),
                "series": [{"label": s.label, "y": _b64(s.y), "style": s.style,
                            **({"colour": s.colour} if s.colour else {}),
                            **({"dash": list(s.dash)} if s.dash else {})} for s in self.series]}

    def html(self) -> str:
        decimated = self.samples > len(self.x)
        shown = (f"{len(self.x)} points: each of {MAX_BUCKETS} stretches of the {self.samples} samples "
                 "drawn by its least and greatest value" if decimated else f"{len(self.x)} samples")
        note = f"{esc(self.note)} · " if self.note else ""
        return (f'<figure class="chart{" tall" if self.tall else ""}" data-chart="{esc(self.key)}" '
                f'data-samples="{self.samples or len(self.x)}" data-drawn="{len(self.x)}">'
                f"<figcaption>{esc(self.title)}</figcaption><canvas></canvas>"
                f'<div class="legend"></div><div class="readout"></div>'
                f'<div class="note">{note}{shown}; drag to zoom, double-click to reset</div></figure>'
                f'<script type="application/json" id="chart-data-{esc(self.key)}">'
                f"{_json_in_html(self.spec())}</script>")


def decimate(x: ArrayLike, ys: Sequence[ArrayLike], buckets: int = MAX_BUCKETS
             ) -> tuple[np.ndarray, list[np.ndarray]]:
    """x and the ys, at most each bucket's least and greatest sample of every y (in time order):
    what a screen of a thousand pixels shows of a long trace, every peak and trough kept. Short
    traces are given back whole."""
    x = np.asarray(x, dtype=float)
    arrays = [np.asarray(y, dtype=float) for y in ys]
    n = x.size
    if n <= 2 * buckets:
        return x, arrays
    width = -(-n // buckets)   # samples a bucket (the last one shorter)
    rows = -(-n // width)
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    starts = np.arange(rows) * width
    for y in arrays:
        padded = np.full(rows * width, np.nan)
        padded[:n] = y
        grid = padded.reshape(rows, width)
        empty = ~np.isfinite(grid).any(axis=1)
        lowest = np.argmin(np.where(np.isfinite(grid), grid, np.inf), axis=1)
        highest = np.argmax(np.where(np.isfinite(grid), grid, -np.inf), axis=1)
        keep[starts + np.where(empty, 0, lowest)] = True
        keep[starts + np.where(empty, 0, highest)] = True
    return x[keep], [y[keep] for y in arrays]


def time_chart(key: str, title: str, x_label: str, y_label: str, x: ArrayLike,
               series: Sequence[Series], note: str = "") -> Chart:
    """A chart of traces against time, decimated where long (`decimate`)."""
    x = np.asarray(x, dtype=float)
    xs, ys = decimate(x, [s.y for s in series])
    return Chart(key, title, x_label, y_label, xs,
                 [Series(s.label, y, s.style, s.colour, s.dash) for s, y in zip(series, ys, strict=True)],
                 samples=x.size, note=note)


def table(head: Sequence[str], rows: Iterable[Sequence[str]], cls: str = "",
          row_classes: Sequence[str] | None = None) -> str:
    """A table of already escaped cells (`cell` makes one)."""
    classes = list(row_classes or [])

    def opening(i: int) -> str:
        return f'<tr class="{esc(classes[i])}">' if i < len(classes) and classes[i] else "<tr>"

    body = "".join(opening(i) + "".join(r) + "</tr>" for i, r in enumerate(rows))
    heads = "".join(f"<th>{esc(h)}</th>" for h in head)
    return f'<table class="{esc(cls)}"><thead><tr>{heads}</tr></thead><tbody>{body}</tbody></table>'


def cell(text: Any, *, num: bool = False, value: float | None = None, link: str | None = None,
         key: str = "") -> str:
    """One <td>: a number right-aligned with its full value in data-value, or a link."""
    attrs = ' class="num"' if num else ""
    if value is not None:
        attrs += f' data-value="{esc(repr(float(value)))}"'
    if key:
        attrs += f' data-key="{esc(key)}"'
    inner = f'<a href="{esc(link)}">{esc(text)}</a>' if link else esc(text)
    return f"<td{attrs}>{inner}</td>"


def record_table(rows: Sequence[tuple[str, Any]]) -> str:
    """Label–value rows, those with no value left out."""
    body = "".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in rows if v not in (None, ""))
    return f'<table class="record"><tbody>{body}</tbody></table>'


@dataclass
class Page:
    title: str
    subtitle: str = ""
    sections: list[str] = field(default_factory=list)
    charts: list[Chart] = field(default_factory=list)

    def add(self, heading: str | None, content: str) -> None:
        self.sections.append((f"<h2>{esc(heading)}</h2>" if heading else "") + content)

    def chart(self, chart: Chart) -> str:
        self.charts.append(chart)
        return chart.html()

    def html(self, footer: str = "") -> str:
        style = _asset("report.css")
        script = _asset("charts.js") if self.charts else ""
        return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
                f'<meta http-equiv="Content-Security-Policy" content="{CSP}">'
                '<meta name="viewport" content="width=device-width, initial-scale=1">'
                f"<title>{esc(self.title)}</title><style>{style}</style></head><body>"
                f"<h1>{esc(self.title)}</h1>"
                + (f'<p class="sub">{esc(self.subtitle)}</p>' if self.subtitle else "")
                + "".join(self.sections)
                + f"<footer>{footer}</footer>"
                + f"<script>{script}\n{_OPEN_DETAILS_FOR_PRINT}</script></body></html>\n")


_OPEN_DETAILS_FOR_PRINT = ('window.addEventListener("beforeprint", () => '
                           'document.querySelectorAll("details").forEach((d) => { d.open = true; }));')


def _b64(values: ArrayLike) -> str:
    return base64.b64encode(np.asarray(values, dtype="<f4").tobytes()).decode("ascii")


def _json_in_html(value: Any) -> str:
    """JSON inside a <script> block: no "</" can end it early."""
    return json.dumps(value, separators=(",", ":")).replace("</", "<\\/")


def _asset(name: str) -> str:
    return resources.files("rrsea_bench.report").joinpath("assets", name).read_text(encoding="utf-8")
