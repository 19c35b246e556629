"""Make the README's pictures from real runs.

    python docs/figures.py [--out DIR] [--only NAME]   # default: every picture, into docs/img

- torque_deflection_high.png: quasi_static on the simulated `high` configuration, as the run drew it;
- zwidth.png: `run impedance_range --controller scheduled` on high, medium and low, the Z-width
  maps overlaid as the command drew them (180 runs: some 15 s on two cores);
- report_page.png, catalogue_site.png: a sine_tracking run's report.html, and the unit page of
  `runs site` over a few runs of two units, each as headless Chromium shows it (Playwright and
  Debian's chromium: the [test] extra and `apt-get install chromium`).

The runs go into a scratch folder; only their figures are kept.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import rrsea_bench

IMG = Path(__file__).resolve().parent / "img"


def torque_deflection(scratch: Path, out: Path) -> str:
    result = rrsea_bench.run("quasi_static", "high", out=scratch / "qs")
    figure = next(p for p in result.plots if p.name == "torque_deflection.png")
    shutil.copyfile(figure, out / "torque_deflection_high.png")
    return f"{result.outcome}: wrote {out / 'torque_deflection_high.png'}"


def zwidth(scratch: Path, out: Path) -> str:
    from rrsea_bench.model.params import load_params, with_controller
    from rrsea_bench.sweep.zwidth import run_impedance_range

    configurations = [(c, with_controller(load_params(c), "scheduled")) for c in ("high", "medium", "low")]
    result = run_impedance_range(rrsea_bench.load_protocol("impedance_range"), configurations, scratch / "zw")
    assert result.figure is not None
    shutil.copyfile(result.figure, out / "zwidth.png")
    return f"{len(result.maps)} maps: wrote {out / 'zwidth.png'}"


def _screenshot(page_path: Path, picture: Path, height: int) -> None:
    from playwright.sync_api import sync_playwright

    from rrsea_bench.report import CHARTS_DRAWN_JS, CHROMIUM_ARGS, chromium_path

    chromium = chromium_path()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=list(CHROMIUM_ARGS))
        page = browser.new_page(viewport={"width": 1100, "height": height})
        page.goto(page_path.as_uri())
        page.wait_for_function(CHARTS_DRAWN_JS)
        page.screenshot(path=str(picture))
        browser.close()


def report_page(scratch: Path, out: Path) -> str:
    result = rrsea_bench.run("sine_tracking", "medium", out=scratch / "st",
                             record=rrsea_bench.RunRecord(unit="SN-0042", operator="ana", station="bench-1"))
    _screenshot(scratch / "st" / "report.html", out / "report_page.png", 1500)
    return f"{result.outcome}: wrote {out / 'report_page.png'}"


def catalogue_site(scratch: Path, out: Path) -> str:
    from rrsea_bench.records.catalog import Catalog
    from rrsea_bench.records.site import write_site

    catalog = scratch / "runs" / "catalog.sqlite"
    for n, (unit, config) in enumerate([("SN-0042", "medium"), ("SN-0042", "medium"), ("SN-0042", "medium"),
                                        ("SN-0043", "high")]):
        rrsea_bench.run("quasi_static", config, out=scratch / "runs" / f"qs-{n}", settings={"seed": n},
                        record=rrsea_bench.RunRecord(unit=unit), outputs=[rrsea_bench.to_catalog(catalog)])
    with Catalog(catalog) as cat:
        write_site(cat, scratch / "runs" / "site")
    _screenshot(scratch / "runs" / "site" / "units" / "SN-0042.html", out / "catalogue_site.png", 1100)
    return f"wrote {out / 'catalogue_site.png'}"


FIGURES = {"torque_deflection": torque_deflection, "zwidth": zwidth, "report_page": report_page,
           "catalogue_site": catalogue_site}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=IMG)
    parser.add_argument("--only", choices=tuple(FIGURES), help="one picture")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, make in FIGURES.items():
        if args.only in (None, name):
            with tempfile.TemporaryDirectory(prefix="rrsea-docs-") as tmp:
                print(make(Path(tmp), args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
