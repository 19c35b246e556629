"""`runs site`: the catalogue as a static web site. DIR/index.html lists every run (filtered in
the page by unit, protocol, configuration, outcome and date), DIR/units/<serial>.html a unit's
runs and the trends of its key figures, DIR/compare.html two runs' metrics side by side; each run
links to the report.html in its own folder (by a path relative to DIR: the site and the runs move
together). Made from a Catalog, so an SQLite file and a PostgreSQL server make the same site.

`serve` serves DIR on 127.0.0.1 only, with the catalogued runs' report pages and nothing else
of the disk: a path the site does not link to is a 404.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import http.server
import json
import os
import threading
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

import numpy as np

from rrsea_bench.errors import ConfigError
from rrsea_bench.log.folder import safe_name, write_atomic
from rrsea_bench.records.catalog import Catalog
from rrsea_bench.records.schema import RunEntry
from rrsea_bench.report.page import Chart, Page, Series, cell, esc

SITE_MARK = "site.json"       # what says a folder is a site this command made (and may remake)
KEY_METRICS = 8               # a unit page's trend charts: the figures most of its runs measured
REPORT = "report.html"


def write_site(cat: Catalog, out: Path) -> list[Path]:
    """The site of every run in `cat` into `out`; the pages written (a unit page of an earlier
    site here whose unit is gone is removed). Raises ConfigError for an `out` that holds files
    this command did not make (nothing of them is written over)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out: {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / SITE_MARK).is_file():
        raise ConfigError(f"--out: {out} holds files `runs site` did not write; give a new or empty folder")
    entries = cat.find(with_metrics=True)
    (out / "units").mkdir(parents=True, exist_ok=True)
    rows = [_row(e, out) for e in entries]
    written = [write_atomic(out / "index.html", index_page(entries, out, cat.name), "--out")]
    by_unit: dict[str, list[RunEntry]] = defaultdict(list)
    for e in entries:
        if e.unit_serial:
            by_unit[e.unit_serial].append(e)
    for serial, runs in sorted(by_unit.items()):
        written.append(write_atomic(out / unit_page_path(serial), unit_page(serial, runs, out), "--out"))
    written.append(write_atomic(out / "compare.html", compare_page(entries, out), "--out"))
    # A unit no longer in the catalogue: its page, made by an earlier site here, goes too.
    for stale in set((out / "units").glob("*.html")) - set(written):
        stale.unlink()
    made = {"catalog": cat.name, "made_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "runs": len(entries), "units": sorted(by_unit), "reports": sorted(
                {r["report"] for r in rows if r["report"]})}
    write_atomic(out / SITE_MARK, json.dumps(made, indent=2) + "\n", "--out")
    return written


def unit_page_path(serial: str) -> str:
    """The unit's page; a serial that is not a safe file name as it is gets its digest too, so
    that two such serials ("SN/1", "SN_1") never share a page."""
    name = safe_name(serial)
    if name != serial:
        name += "-" + hashlib.sha256(serial.encode()).hexdigest()[:8]
    return f"units/{name}.html"


def report_of(entry: RunEntry) -> Path | None:
    """The run's report.html (a Z-width map's: its grid's page), where its folder holds one."""
    page = Path(entry.path).parent / REPORT
    return page if page.is_file() else None


def _relative(target: Path, out: Path, start: str = "") -> str:
    return os.path.relpath(target, out / start).replace(os.sep, "/")


def _row(e: RunEntry, out: Path, start: str = "") -> dict[str, Any]:
    report = report_of(e)
    return {"id": e.id, "started": e.to_dict()["started_utc"], "protocol": e.protocol or "",
            "configuration": e.configuration or "", "unit": e.unit_serial or "", "operator": e.operator or "",
            "station": e.station or "", "outcome": e.outcome or "unjudged", "note": e.note or "",
            "report": _relative(report, out, start) if report else ""}


def _runs_table(entries: Sequence[RunEntry], out: Path, start: str = "") -> str:
    """The runs, one row each carrying its filter fields (data-unit, data-protocol, …)."""
    head = ["run", "started (UTC)", "protocol", "configuration", "unit", "operator", "station", "outcome",
            "note"]
    body = []
    for e in entries:
        r = _row(e, out, start)
        unit = (cell(r["unit"], link=_relative(out / unit_page_path(r["unit"]), out, start))
                if r["unit"] else cell(""))
        note = r["note"] if r["report"] else (
            f"{r['note']} (no report.html: `rrsea-bench report {Path(e.path).parent}` makes it)").strip()
        verdict = esc(r["outcome"])
        outcome = f'<td class="outcome"><span class="verdict {verdict}">{verdict}</span></td>'
        fields = "".join(f' data-{k}="{esc(r[k])}"' for k in ("unit", "protocol", "configuration", "outcome",
                                                              "started", "id"))
        body.append(f"<tr{fields}>" + "".join([
            cell(f"#{r['id']}", link=r["report"] or None), cell(r["started"]), cell(r["protocol"]),
            cell(r["configuration"]), unit, cell(r["operator"]), cell(r["station"]), outcome, cell(note)])
            + "</tr>")
    heads = "".join(f"<th>{esc(h)}</th>" for h in head)
    return f'<table class="runs"><thead><tr>{heads}</tr></thead><tbody>{"".join(body)}</tbody></table>'


def _select(name: str, label: str, values: Sequence[str]) -> str:
    options = "".join(f'<option value="{esc(v)}">{esc(v or "(none)")}</option>' for v in values)
    return (f'<label>{esc(label)} <select data-filter="{esc(name)}"><option value="*">all</option>{options}'
            "</select></label>")


FILTER_SCRIPT = """
(function () {
  const rows = Array.from(document.querySelectorAll("table.runs tbody tr"));
  const selects = Array.from(document.querySelectorAll("[data-filter]"));
  const since = document.getElementById("since"), until = document.getElementById("until");
  const count = document.getElementById("count");
  function apply() {
    let shown = 0;
    for (const r of rows) {
      let ok = selects.every((s) => s.value === "*" || r.dataset[s.dataset.filter] === s.value);
      const day = r.dataset.started.slice(0, 10);
      if (since.value && day < since.value) ok = false;
      if (until.value && day > until.value) ok = false;
      r.hidden = !ok;
      if (ok) shown++;
    }
    count.textContent = shown + " of " + rows.length + " runs";
  }
  for (const s of [...selects, since, until]) s.addEventListener("input", apply);
  const asked = new URLSearchParams(location.search);
  for (const s of selects) if (asked.has(s.dataset.filter)) s.value = asked.get(s.dataset.filter);
  apply();
})();
"""


def index_page(entries: Sequence[RunEntry], out: Path, name: str) -> str:
    page = Page("Run catalogue", f"{len(entries)} runs in {name}")

    def values(key: str) -> list[str]:
        return sorted({str(getattr(e, key) or "") for e in entries})

    outcomes = sorted({e.outcome or "unjudged" for e in entries})
    units = [u for u in values("unit_serial") if u]
    filters = ('<div class="filters noprint">' + _select("unit", "unit", values("unit_serial"))
               + _select("protocol", "protocol", values("protocol"))
               + _select("configuration", "configuration", values("configuration"))
               + _select("outcome", "outcome", outcomes)
               + '<label>from <input type="date" id="since"></label><label>to <input type="date" id="until">'
               + '</label><span id="count"></span></div>')
    page.add(None, filters + _runs_table(entries, out) + f"<script>{FILTER_SCRIPT}</script>")
    if units:
        page.add("Units", "<ul>" + "".join(
            f'<li><a href="{esc(unit_page_path(u))}">{esc(u)}</a> '
            f"({sum(e.unit_serial == u for e in entries)} runs)</li>" for u in units) + "</ul>")
    page.add(None, '<p><a href="compare.html">Compare two runs</a></p>')
    return page.html(f"rrsea-bench · runs site · {esc(name)}")


def key_metrics(runs: Sequence[RunEntry]) -> list[str]:
    """The figures most of these runs measured (twice or more), timing left out."""
    counts = Counter(name for e in runs for name, m in e.metrics.items()
                     if m.value is not None and not name.startswith("timing.") and name != "samples")
    return [name for name, n in counts.most_common(KEY_METRICS) if n >= 2]


def unit_page(serial: str, runs: Sequence[RunEntry], out: Path) -> str:
    page = Page(f"Unit {serial}", f"{len(runs)} runs, {runs[-1].to_dict()['started_utc']} to "
                                  f"{runs[0].to_dict()['started_utc']}")
    page.add("Runs", _runs_table(runs, out, "units"))
    oldest = min(e.started_utc for e in runs)
    charts = []
    for n, name in enumerate(key_metrics(runs)):
        measured = [(e.started_utc, e.configuration or "", e.metrics[name])
                    for e in sorted(runs, key=lambda e: (e.started_utc, e.id))   # oldest first
                    if name in e.metrics and e.metrics[name].value is not None]
        seconds = np.array([(t - oldest).total_seconds() for t, _, _ in measured])
        scale, unit_of_time = _time_scale(float(seconds.max()))
        since = f"{unit_of_time} since {oldest:%Y-%m-%d %H:%M} UTC"
        by_config = sorted({c for _, c, _ in measured})
        series = [Series(c or "(no configuration)", np.array([m.value if cc == c else np.nan
                                                              for _, cc, m in measured], dtype=float),
                         style="both") for c in by_config]
        unit = next((m.unit for _, _, m in measured if m.unit), "")
        charts.append(page.chart(Chart(f"trend-{n}", name, since,
                                       f"{name} ({unit})" if unit else name, seconds / scale, series,
                                       kind="xy", samples=len(measured))))
    page.add("Trends of its key figures", "".join(charts) or '<p class="note">fewer than two runs measured '
                                                             "any one figure</p>")
    return page.html('rrsea-bench · <a href="../index.html">all runs</a>')


def _time_scale(span_s: float) -> tuple[float, str]:
    """Seconds in the trend axis' unit, chosen for the span of the runs."""
    for scale, name in ((86400.0 * 2, "days"), (3600.0 * 2, "hours"), (120.0, "minutes")):
        if span_s >= scale:
            return scale / 2, name
    return 1.0, "seconds"


COMPARE_SCRIPT = """
(function () {
  const runs = JSON.parse(document.getElementById("runs-data").textContent);
  const a = document.getElementById("a"), b = document.getElementById("b");
  const out = document.getElementById("compared");
  for (const sel of [a, b]) for (const r of runs) {
    const o = document.createElement("option");
    o.value = String(r.id);
    o.textContent = ["#" + r.id, r.protocol, r.configuration, r.unit, r.started].join(" ");
    sel.append(o);
  }
  const asked = new URLSearchParams(location.search);
  if (asked.has("a")) a.value = asked.get("a");
  if (asked.has("b")) b.value = asked.get("b"); else if (runs.length > 1) b.value = String(runs[1].id);
  function fmt(v) { return v === null ? "—" : String(Number(v.toPrecision(4))); }
  function show() {
    const ra = runs.find((r) => String(r.id) === a.value), rb = runs.find((r) => String(r.id) === b.value);
    if (!ra || !rb) return;
    const names = [...new Set([...Object.keys(ra.metrics), ...Object.keys(rb.metrics)])];
    out.textContent = "";
    const head = document.createElement("tr");
    for (const h of ["metric", "unit", "#" + ra.id, "#" + rb.id, "difference"]) {
      const th = document.createElement("th"); th.textContent = h; head.append(th);
    }
    out.append(head);
    for (const n of names) {
      const ma = ra.metrics[n], mb = rb.metrics[n];
      const tr = document.createElement("tr");
      tr.dataset.metric = n;
      const va = ma ? ma.value : null, vb = mb ? mb.value : null;
      const cells = [n, (ma || mb).unit, fmt(va), fmt(vb), va !== null && vb !== null ? fmt(vb - va) : ""];
      cells.forEach((t, i) => { const td = document.createElement("td"); td.textContent = t;
        if (i >= 2) td.className = "num"; tr.append(td); });
      if ((ma && ma.passed === false) || (mb && mb.passed === false)) tr.className = "failed";
      out.append(tr);
    }
  }
  a.addEventListener("input", show); b.addEventListener("input", show);
  show();
})();
"""


def compare_page(entries: Sequence[RunEntry], out: Path) -> str:
    data = [{**_row(e, out), "metrics": {m.name: {"value": m.value, "unit": m.unit, "passed": m.passed}
                                         for m in e.metrics.values()}} for e in entries]
    page = Page("Compare two runs", "every metric of the two, and B − A")
    text = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    page.add(None, '<div class="filters"><label>A <select id="a"></select></label>'
                   '<label>B <select id="b"></select></label></div><table id="compared"></table>'
                   f'<script type="application/json" id="runs-data">{text}</script>'
                   f"<script>{COMPARE_SCRIPT}</script>")
    return page.html('rrsea-bench · <a href="index.html">all runs</a>')


# -- serving ----------------------------------------------------------------------------------------

def allowed_files(out: Path) -> tuple[str, dict[str, Path]]:
    """The index's URL path, and URL path → file for the site's own pages and the run reports it
    links to, nothing else: URLs are paths from the folder DIR and every run share, so the pages'
    relative links hold as they do on disk."""
    made = json.loads((out / SITE_MARK).read_text(encoding="utf-8"))
    pages = [p.resolve() for p in out.rglob("*.html")]
    reports = [(out / relative).resolve() for relative in made.get("reports", [])]
    root = Path(os.path.commonpath([out.resolve(), *reports]))
    files = {"/" + p.relative_to(root).as_posix(): p for p in [*pages, *reports]}
    return "/" + (out.resolve() / "index.html").relative_to(root).as_posix(), files


@contextmanager
def serving(out: Path, port: int = 8000) -> Iterator[tuple[str, Callable[[], None]]]:
    """An HTTP server of the site on 127.0.0.1:port (0: any free one): the index's URL and a
    function that serves until the context ends. Raises ConfigError for a port in use."""
    index, files = allowed_files(out)

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            path = unquote(urlparse(self.path).path)
            if path == "/":
                self.send_response(302)
                self.send_header("Location", index)
                self.end_headers()
                return
            target = files.get(path)
            if target is None or not target.is_file():
                self.send_error(404, "not a page of this site")
                return
            body = target.read_bytes()
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: Any) -> None:
            pass

    try:
        server = http.server.ThreadingHTTPServer(("127.0.0.1", port), Handler)
    except OSError as e:
        raise ConfigError(f"--port: cannot serve on 127.0.0.1:{port} ({e.strerror})") from e
    bound = int(server.server_address[1])
    stop = threading.Event()

    def serve() -> None:
        server.timeout = 0.2
        while not stop.is_set():
            server.handle_request()

    try:
        yield f"http://127.0.0.1:{bound}{index}", serve
    finally:
        stop.set()
        server.server_close()
