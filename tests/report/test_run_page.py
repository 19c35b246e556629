"""report.html of a run, opened in a real headless Chromium: what a user sees is what the run
recorded. The oracle is the run's own files, read by other code than the page's: metrics.json for
the verdict and the values, the MCAP log (read back by the mcap reader) for every trace's samples,
their extremes (min–max decimation keeps each), and the count the page says it drew."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.report.page import MAX_BUCKETS
from rrsea_bench.runner import run_protocol
from tests.helpers import forked_cli

DATA = Path(__file__).resolve().parents[1] / "data"
ROOT = Path(__file__).resolve().parents[2]
SHORT_CHIRP = (ROOT / "protocols" / "chirp_closed_loop.toml").read_text().replace(
    "period_s = 10.0", "period_s = 2.0").replace("periods = 5", "periods = 3").replace(
    "f1_hz = 30.0", "f1_hz = 20.0").replace('name = "chirp_closed_loop"', 'name = "chirp_short"')


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("pages")
    chirp = root / "chirp_short.toml"
    chirp.write_text(SHORT_CHIRP)
    out = {}
    for name, protocol in (("tiny", DATA / "tiny_quasi_static.toml"),
                           ("sine", DATA / "sweep_sine_tracking.toml"), ("chirp", chirp)):
        out[name] = root / name
        run_protocol(load_protocol(str(protocol)), load_params("high"), "sim", out[name])
    return out


def chart(page: Any, key: str) -> dict[str, Any]:
    """What the page drew of one chart: its x and every series, as the browser decoded them."""
    return page.evaluate("""key => { const c = window.rrseaCharts[key];
        const list = a => Array.from(a, v => Number.isFinite(v) ? v : null);
        return {x: list(c.x), series: c.series.map(s => ({label: s.label, y: list(s.y)})),
                points: Number(c.figure.dataset.points),
                samples: Number(c.figure.dataset.samples)}; }""", key)


def finite(values: list[float | None]) -> np.ndarray:
    return np.array([v for v in values if v is not None], dtype=float)


@pytest.mark.parametrize("name", ["tiny", "sine"])
def test_the_page_shows_what_the_run_recorded(runs: dict[str, Path], open_page: Any, name: str) -> None:
    folder = runs[name]
    metrics = json.loads((folder / "metrics.json").read_text())
    log = load_run(folder / "run.mcap")
    seen = open_page((folder / "report.html").as_uri())
    page = seen.page
    assert page.text_content("#verdict") == metrics["outcome"]
    assert seen.errors == []
    assert seen.requests == [(folder / "report.html").as_uri()]   # the page itself, nothing else
    for metric, value in metrics["metrics"].items():
        cell = page.locator(f'td[data-key="{metric}"] + td')
        assert float(cell.get_attribute("data-value")) == value
        shown = cell.text_content()
        assert shown == (str(int(value)) if value == int(value) else f"{value:.4g}")
    # Every trace: the samples the log holds, or (a long one) each bucket's least and greatest.
    samples = len(log.samples)
    torque = chart(page, "torque")
    assert torque["samples"] == samples
    t = log.samples["t_s"].to_numpy()
    if samples <= 2 * MAX_BUCKETS:
        assert torque["points"] == samples
        assert np.allclose(finite(torque["x"]), t.astype(np.float32))
    else:
        assert torque["points"] < samples and torque["points"] <= 2 * MAX_BUCKETS * len(torque["series"]) + 2
    assert page.locator('figure[data-chart="torque"] .note').text_content().startswith(
        f"{torque['points']} samples" if torque["points"] == samples else f"{torque['points']} points")
    for s in torque["series"]:
        column = {"spring estimate τ_e(β)": "tau_model_nm", "torque sensor": "tau_sensor_nm",
                  "desired τ_d": "tau_desired_nm"}[s["label"]]
        recorded = log.samples[column].to_numpy(dtype=float)
        drawn = finite(s["y"])
        assert drawn.max() == pytest.approx(np.nanmax(recorded), rel=1e-6)
        assert drawn.min() == pytest.approx(np.nanmin(recorded), rel=1e-6)
    angles = chart(page, "angles")
    beta = finite(angles["series"][0]["y"])
    assert beta.max() == pytest.approx(math.degrees(log.samples["deflection_rad"].max()), rel=1e-5)
    loop = chart(page, "loop")
    step = max(1, samples // 6000)
    assert loop["points"] == len(range(0, samples, step))


def test_hover_zoom_and_print(runs: dict[str, Path], open_page: Any, tmp_path: Path) -> None:
    """What a person does with a chart: hover reads a value out, a dragged box zooms, a
    double-click goes back; printed, the page is A4 pages, nothing folded away."""
    seen = open_page((runs["sine"] / "report.html").as_uri(), viewport={"width": 1200, "height": 900})
    page = seen.page
    canvas = page.locator('figure[data-chart="torque"] canvas')
    canvas.scroll_into_view_if_needed()
    box = canvas.bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
    readout = page.locator('figure[data-chart="torque"] .readout').text_content()
    assert re.match(r"time \(s\) 1\.\d+ · ", readout), readout
    page.mouse.move(box["x"] + box["width"] * 0.3, box["y"] + box["height"] * 0.2)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.6, box["y"] + box["height"] * 0.8, steps=5)
    page.mouse.up()
    home = page.evaluate("window.rrseaCharts.torque.home")
    view = page.evaluate("window.rrseaCharts.torque.view")
    assert page.get_attribute('figure[data-chart="torque"]', "data-zoomed") == "1"
    assert home["x0"] < view["x0"] < view["x1"] < home["x1"]
    assert 0.2 < (view["x1"] - view["x0"]) / (home["x1"] - home["x0"]) < 0.4   # a third dragged
    page.mouse.dblclick(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
    assert page.evaluate("window.rrseaCharts.torque.view") == home
    page.locator('figure[data-chart="torque"] .legend-item').first.click()   # a series hidden
    assert page.evaluate("window.rrseaCharts.torque.series.filter(s => !s.shown).length") == 1
    pdf = page.pdf(format="A4", print_background=True)
    pages = re.findall(rb"/Type\s*/Page[^s]", pdf)
    boxes = {tuple(float(v) for v in m.split()) for m in re.findall(rb"/MediaBox\s*\[([^\]]+)\]", pdf)}
    assert pdf[:5] == b"%PDF-" and 2 <= len(pages) <= 12, len(pages)
    assert len(boxes) == 1
    assert next(iter(boxes)) == pytest.approx((0, 0, 595.3, 841.9), abs=1.5)   # A4 in points
    page.emulate_media(media="print")
    assert page.locator(".readout").first.is_hidden()
    assert page.evaluate("document.querySelectorAll('details:not([open])').length") == 0
    assert seen.errors == []


def test_a_chirp_page_has_its_bode_with_coherence(runs: dict[str, Path], open_page: Any) -> None:
    """Magnitude, phase and coherence at each frequency the analysis estimated over the excited
    band; the coherent ones apart from those below the threshold, as the analysis believes them."""
    from rrsea_bench.analysis.analyses import chirp_responses, params_from_log
    from rrsea_bench.analysis.metrics import MIN_COHERENCE

    log = load_run(runs["chirp"] / "run.mcap")
    seen = open_page((runs["chirp"] / "report.html").as_uri())
    exc = log.config["excitation"]
    for name, f, h, coh in chirp_responses(log, params_from_log(log)):
        band = (f >= exc["exact_f0_hz"]) & (f <= exc["exact_f1_hz"])
        bode = chart(seen.page, f"bode-{name}")
        assert bode["points"] == int(band.sum())
        coherent = [v is not None for v in bode["series"][0]["y"]]
        assert coherent == list(coh[band] >= MIN_COHERENCE)
        magnitude = finite(bode["series"][0]["y"])
        believed = h[band][coh[band] >= MIN_COHERENCE]
        assert magnitude == pytest.approx(20 * np.log10(np.abs(believed)), abs=1e-4)
        gamma = chart(seen.page, f"coherence-{name}")
        assert finite(gamma["series"][0]["y"]) == pytest.approx(coh[band], abs=1e-6)
    assert seen.errors == []


def test_a_minutes_run_makes_a_page_under_its_budget(tmp_path: Path) -> None:
    """"A minute's run makes a page under 1.5 MB" (README): a minute of sine tracking, its
    figures inline and every trace decimated as stated (benchmarks/report_page.py times it)."""
    protocol = tmp_path / "minute.toml"
    protocol.write_text((DATA / "sweep_sine_tracking.toml").read_text()
                        .replace("frequency_hz = 1.0", "frequency_hz = 0.5")
                        .replace("cycles = 3", "cycles = 30"))
    run_protocol(load_protocol(str(protocol)), load_params("high"), "sim", tmp_path / "run")
    assert len(load_run(tmp_path / "run" / "run.mcap").samples) >= 60_000
    assert (tmp_path / "run" / "report.html").stat().st_size < 1_500_000


def test_report_makes_the_page_again_from_the_log_alone(runs: dict[str, Path], tmp_path: Path) -> None:
    """`rrsea-bench report LOG`: a copy of the log alone (its verdict attached) gives the page
    the run wrote, but for the figures it has no folder to take from; a folder's metrics.json is
    never written over."""
    copy = tmp_path / "copy.mcap"
    copy.write_bytes((runs["tiny"] / "run.mcap").read_bytes())
    done = forked_cli.run(["report", str(copy)], tmp_path)
    assert done.returncode == 0, done.stderr
    page = (tmp_path / "copy.html").read_text()
    original = (runs["tiny"] / "report.html").read_text()
    metric_rows = re.compile(r'<td data-key="[^"]+">.*?</tr>')
    assert metric_rows.findall(page) == metric_rows.findall(original) != []
    damaged = tmp_path / "damaged.mcap"   # a byte flipped mid-log: read past with --recover
    data = bytearray(copy.read_bytes())
    data[len(data) // 2] ^= 0x10
    damaged.write_bytes(bytes(data))
    done = forked_cli.run(["report", str(damaged), "--recover"], tmp_path)
    assert done.returncode == 0, done.stderr
    shown = (tmp_path / "damaged.html").read_text()
    left = len(load_run(damaged, recover=True).samples)
    assert 'class="verdict unjudged" id="verdict">PASS as recorded<' in shown
    assert f'data-chart="torque" data-samples="{left}"' in shown and left < len(load_run(copy).samples)
    refused = forked_cli.run(["report", str(runs["tiny"]), "-o", str(runs["tiny"] / "metrics.json")],
                             tmp_path)
    assert refused.returncode == 2 and "metrics.json" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1
    assert json.loads((runs["tiny"] / "metrics.json").read_text())["outcome"] == "PASS"
