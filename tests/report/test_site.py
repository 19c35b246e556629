"""`rrsea-bench runs site`: the catalogue in a real Chromium, from disk and served on 127.0.0.1.
The oracle is the catalogue itself (`runs list --json`, the metrics it holds) and the runs'
metrics.json: the rows the filters leave, a unit's trend against its runs' values, two runs'
metrics side by side."""

from __future__ import annotations

import re
import signal
import subprocess
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from rrsea_bench.model.params import load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.records.catalog import Catalog
from rrsea_bench.records.outputs import to_catalog
from rrsea_bench.result import RunRecord
from rrsea_bench.runner import run_protocol
from tests.helpers import forked_cli

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """runs/: two units, SN-A's three runs (one FAILs its limit) and SN-B's one, in a catalogue."""
    root = tmp_path_factory.mktemp("site")
    tight = root / "tight.toml"
    tiny = DATA / "tiny_quasi_static.toml"
    tight.write_text(tiny.read_text() + "\n[limits]\nhysteresis_nm = { max = 0.001 }\n")
    catalog = root / "runs" / "catalog.sqlite"
    plan = [("SN-A", "medium", tiny), ("SN-A", "medium", tight), ("SN-A", "medium", tiny),
            ("SN-B", "high", tiny)]
    for n, (unit, config, protocol) in enumerate(plan):
        run_protocol(load_protocol(str(protocol)), load_params(config), "sim", root / "runs" / f"r{n}",
                     record=RunRecord(unit, "ana"), outputs=[to_catalog(catalog)], settings={"seed": n})
    done = forked_cli.run(["runs", "site", "--out", str(root / "runs" / "site"), "--catalog", str(catalog)],
                          root)
    assert done.returncode == 0, done.stderr
    return root


def listed(lab: Path) -> list[dict[str, Any]]:
    with Catalog(lab / "runs" / "catalog.sqlite") as cat:
        return [e.to_dict() for e in cat.find(with_metrics=True)]


def test_the_index_filters_runs_by_unit_outcome_and_date(lab: Path, open_page: Any) -> None:
    runs = listed(lab)
    seen = open_page((lab / "runs" / "site" / "index.html").as_uri())
    page = seen.page

    def shown() -> list[int]:
        return [int(i) for i in page.eval_on_selector_all("table.runs tbody tr:not([hidden])",
                                                         "rows => rows.map(r => r.dataset.id)")]

    assert shown() == [r["id"] for r in runs]
    page.select_option('select[data-filter="unit"]', "SN-A")
    assert shown() == [r["id"] for r in runs if r["unit_serial"] == "SN-A"]
    page.select_option('select[data-filter="outcome"]', "FAIL")
    assert shown() == [r["id"] for r in runs if r["unit_serial"] == "SN-A" and r["outcome"] == "FAIL"] != []
    page.select_option('select[data-filter="outcome"]', "*")
    day = runs[0]["started_utc"][:10]
    page.fill("#since", "2000-01-01")
    page.fill("#until", "2000-12-31")
    assert shown() == []
    page.fill("#until", day)
    assert len(shown()) == 3
    assert page.text_content("#count") == "3 of 4 runs"
    link = page.locator('table.runs tbody tr:not([hidden]) a[href$="report.html"]').first
    run_id = int(link.text_content().lstrip("#"))
    link.click()
    page.wait_for_load_state("load")
    entry = next(r for r in runs if r["id"] == run_id)
    assert page.url == (Path(entry["path"]).parent / "report.html").as_uri()
    assert page.text_content("#verdict") == entry["outcome"]
    assert seen.errors == [] and all(u.startswith("file://") for u in seen.requests)


def test_a_units_page_trends_its_figures_and_two_runs_compare(lab: Path, open_page: Any) -> None:
    runs = [r for r in listed(lab) if r["unit_serial"] == "SN-A"]
    seen = open_page((lab / "runs" / "site" / "units" / "SN-A.html").as_uri())
    page = seen.page
    assert page.locator("table.runs tbody tr").count() == 3
    keys = page.eval_on_selector_all(
        "figure.chart", "f => f.map(x => [x.dataset.chart, x.querySelector('figcaption').textContent])")
    titles = dict(keys)
    trend = next(k for k, t in titles.items() if t == "hysteresis_nm")
    drawn = page.evaluate("k => Array.from(window.rrseaCharts[k].series[0].y)", trend)
    oldest_first = sorted(runs, key=lambda r: (r["started_utc"], r["id"]))
    assert drawn == pytest.approx([r["metrics"]["hysteresis_nm"]["value"] for r in oldest_first], rel=1e-6)
    a, b = runs[0], runs[1]
    page.goto((lab / "runs" / "site" / "compare.html").as_uri() + f"?a={a['id']}&b={b['id']}")
    row = page.locator('#compared tr[data-metric="hysteresis_nm"] td').all_text_contents()
    va, vb = a["metrics"]["hysteresis_nm"]["value"], b["metrics"]["hysteresis_nm"]["value"]
    assert float(row[2]) == pytest.approx(va, rel=1e-3) and float(row[3]) == pytest.approx(vb, rel=1e-3)
    assert float(row[4]) == pytest.approx(vb - va, rel=1e-3)
    failed = page.locator("#compared tr.failed").count()
    assert failed == (1 if "FAIL" in (a["outcome"], b["outcome"]) else 0)
    assert seen.errors == []


def test_the_site_is_served_on_loopback_with_nothing_else_of_the_disk(lab: Path, open_page: Any) -> None:
    site = lab / "runs" / "site"
    server = subprocess.Popen([forked_cli.CLI, "runs", "site", "--out", str(site), "--catalog",
                               str(lab / "runs" / "catalog.sqlite"), "--serve", "--port", "0"],
                              cwd=lab, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert server.stdout is not None
        url = None
        for line in server.stdout:
            if (found := re.search(r"serving (http://127\.0\.0\.1:\d+/\S+)", line)):
                url = found.group(1)
                break
        assert url is not None, server.stderr.read() if server.stderr else ""
        seen = open_page(url)
        assert seen.page.locator("table.runs tbody tr").count() == 4
        seen.page.locator('a[href$="report.html"]').first.click()
        seen.page.wait_for_load_state("load")
        assert seen.page.locator("#verdict").count() == 1
        base = url.split("/runs/")[0] if "/runs/" in url else url.rsplit("/", 2)[0]
        for secret in ("/runs/catalog.sqlite", "/runs/r0/run.mcap", "/etc/passwd", "/runs/r0/metrics.json"):
            with pytest.raises(urllib.error.HTTPError) as refused:
                urllib.request.urlopen(base + secret, timeout=10)
            assert refused.value.code == 404
        assert seen.errors == [] and all(u.startswith(url.split("/", 3)[0] + "//" + url.split("/")[2])
                                         for u in seen.requests)
    finally:
        server.send_signal(signal.SIGINT)
        out, err = server.communicate(timeout=30)
    assert server.returncode == 0, err
    assert "stopped" in out


def test_site_refuses_a_folder_it_did_not_make(lab: Path, tmp_path: Path) -> None:
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "index.html").write_text("my own page")
    done = forked_cli.run(["runs", "site", "--out", str(mine), "--catalog",
                           str(lab / "runs" / "catalog.sqlite")], tmp_path)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "did not write" in done.stderr and (mine / "index.html").read_text() == "my own page"


def test_a_site_made_again_drops_the_page_of_a_unit_gone(lab: Path, tmp_path: Path) -> None:
    """The same folder made again from a catalogue without SN-B: SN-B's page goes, SN-A's stays."""
    site = tmp_path / "site"

    def make(catalog: Path) -> list[str]:
        done = forked_cli.run(["runs", "site", "--out", str(site), "--catalog", str(catalog)], tmp_path)
        assert done.returncode == 0, done.stderr
        return sorted(p.name for p in (site / "units").iterdir())

    assert make(lab / "runs" / "catalog.sqlite") == ["SN-A.html", "SN-B.html"]
    with Catalog(tmp_path / "only_a.sqlite") as cat:
        for n in range(3):   # the lab's runs r0-r2 are SN-A's, r3 SN-B's
            cat.index_run(lab / "runs" / f"r{n}")
    assert make(tmp_path / "only_a.sqlite") == ["SN-A.html"]


def test_a_units_name_is_text_on_every_page_and_never_shares_a_page(tmp_path: Path, open_page: Any) -> None:
    """A serial or note that is markup, or a path: shown as text, run by nothing; two serials
    that make the same file name ("SN/1", "SN_1") get pages of their own."""
    import datetime as dt

    from rrsea_bench.records.schema import Metric, RunEntry
    from rrsea_bench.records.site import compare_page, index_page, unit_page, unit_page_path

    hostile = "<script>document.title='owned'</script>"
    entries = [RunEntry({"id": i, "path": str(tmp_path / f"r{i}" / "run.mcap"),
                         "started_utc": dt.datetime(2026, 1, 1 + i), "protocol": "p", "configuration": "c",
                         "unit_serial": serial, "operator": hostile, "station": "", "note": hostile,
                         "outcome": "PASS"}, {"x": Metric("x", float(i), "N·m")})
               for i, serial in enumerate((hostile, "SN/1", "SN_1"), start=1)]
    paths = {unit_page_path(e.unit_serial) for e in entries}
    assert len(paths) == 3 and all(p.startswith("units/") and "/" not in p[6:] for p in paths)
    (tmp_path / "units").mkdir()
    pages = {"index.html": index_page(entries, tmp_path, "c.sqlite"),
             "compare.html": compare_page(entries, tmp_path),
             unit_page_path(hostile): unit_page(hostile, entries[:1], tmp_path)}
    for name, html in pages.items():
        (tmp_path / name).write_text(html)
        seen = open_page((tmp_path / name).as_uri())
        assert seen.page.title() != "owned" and seen.errors == [], name
        assert hostile in seen.page.text_content("body"), name
