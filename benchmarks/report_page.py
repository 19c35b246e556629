"""A 1-minute run's report.html: how much it weighs and how long Chromium takes to show it.

    python benchmarks/report_page.py [--repeat 7] [--seconds 60]

The budget (the page's promise, issue 29): **under 1.5 MB** and **open in under a second** (from
the navigation's start to every chart drawn, in headless Chromium, the page on a local disk).
Prints the page's size, how much of it is chart data and inline figures, the time to make it
from the run's log (the part of every run's cost the page adds), and the median, fastest and
slowest of --repeat loads, each in a fresh browser context (no cache). Exits 1 when a median is
over its budget. Needs Chromium (`apt-get install chromium`) and Playwright (the [test] extra).
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.report import CHARTS_DRAWN_JS, CHROMIUM_ARGS, chromium_path
from rrsea_bench.report.run_page import payload_of, run_page
from rrsea_bench.runner import run_protocol

BUDGET_BYTES = 1_500_000
BUDGET_OPEN_S = 1.0
MINUTE_OF_TRACKING = """
name = "sine_tracking_minute"
fixture = "locked"
mode = "torque"
settle_s = 0.5
analysis = "tracking"
[excitation]
kind = "sine"
amplitude = 8.0
frequency_hz = 0.5
cycles = {cycles}
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    chromium = chromium_path()
    if chromium is None:
        print("no Chromium here: apt-get install chromium", file=sys.stderr)
        return 2
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        protocol = Path(tmp) / "minute.toml"
        protocol.write_text(MINUTE_OF_TRACKING.format(cycles=round(args.seconds * 0.5)))
        out = Path(tmp) / "run"
        run_protocol(load_protocol(str(protocol)), load_params("high"), "sim", out)
        page_path = out / "report.html"
        html = page_path.read_text()
        log = load_run(out / "run.mcap")
        made = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            run_page(log, payload_of(log) or {}, sorted(out.glob("*.png")))
            made.append(time.perf_counter() - t0)
        blocks = re.findall(r'<script type="application/json"[^>]*>.*?</script>', html, re.S)
        data = sum(len(m) for m in blocks)
        images = sum(len(m) for m in re.findall(r'src="data:image/[^"]*"', html))
        opened = []
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=list(CHROMIUM_ARGS))
            for _ in range(args.repeat):
                ctx = browser.new_context()
                page = ctx.new_page()
                page.goto(page_path.as_uri())
                page.wait_for_function(CHARTS_DRAWN_JS)
                opened.append(page.evaluate("performance.now()") / 1000.0)   # since the navigation began
                ctx.close()
            browser.close()
    size = len(html.encode())
    print(f"a {args.seconds:.0f} s run ({len(log.samples)} samples): report.html {size / 1e6:.2f} MB "
          f"(budget {BUDGET_BYTES / 1e6:.1f} MB): chart data {data / 1e6:.2f} MB, "
          f"inline figures {images / 1e6:.2f} MB")
    print(f"made from its log: median {statistics.median(made) * 1e3:.0f} ms over {args.repeat}")
    print(f"opened in Chromium, every chart drawn: median {statistics.median(opened) * 1e3:.0f} ms "
          f"(fastest {min(opened) * 1e3:.0f}, slowest {max(opened) * 1e3:.0f}; "
          f"budget {BUDGET_OPEN_S * 1e3:.0f} ms)")
    return 0 if size < BUDGET_BYTES and statistics.median(opened) < BUDGET_OPEN_S else 1


if __name__ == "__main__":
    sys.exit(main())
