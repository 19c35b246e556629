"""`run all`'s report.html (the README's `run all --out runs/suite`, conftest.py's suite_run) in
a real Chromium: the paper's table beside ours with the rows beyond 2× marked as summary.json
marks them, and a link from the suite's page to a run's page that opens on that run's verdict."""

from __future__ import annotations

import json
from typing import Any

import pytest

from tests.helpers.suite import SuiteRun

# The one worker that runs the suite (conftest.py suite_run) runs this module too.
pytestmark = pytest.mark.xdist_group("run_all")


def test_the_suite_page_marks_the_papers_rows_and_links_every_run(suite_run: SuiteRun,
                                                                  open_page: Any) -> None:
    summary = json.loads((suite_run.out_dir / "summary.json").read_text())
    seen = open_page((suite_run.out_dir / "report.html").as_uri())
    page = seen.page
    every = [o for by in summary["outcomes"].values() for o in by.values()]
    expected = "PASS" if all(o == "PASS" for o in every) else "FAIL"
    assert page.text_content("#verdict") == expected
    beyond = page.locator("tr.beyond").all_text_contents()
    marked = sum(r["beyond_factor_2"] for r in summary["comparison"])
    assert len([r for r in beyond if "beyond 2×" in r]) == marked > 0
    links = page.locator('a[href$="/report.html"]')
    runs = sum(len(by) for by in summary["outcomes"].values())
    assert links.count() == runs
    first = links.first
    href = first.get_attribute("href")
    first.click()
    page.wait_for_load_state("load")
    assert page.url == (suite_run.out_dir / href).as_uri()
    metrics = json.loads((suite_run.out_dir / href).with_name("metrics.json").read_text())
    assert page.text_content("#verdict") == metrics["outcome"]
    assert all(url.startswith("file://") for url in seen.requests), seen.requests
    assert seen.errors == []
