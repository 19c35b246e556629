"""A real headless Chromium (Debian's, which .ci/run installs) driven by Playwright, for the
report pages. Every request a page makes is recorded: a report must fetch nothing."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest

from rrsea_bench.report import CHROMIUM_ARGS, chromium_path


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    executable = chromium_path()
    if executable is None:
        message = "no Chromium here (`apt-get install chromium`, as .ci/run does)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=executable, args=list(CHROMIUM_ARGS), headless=True)
        yield chromium
        chromium.close()


@dataclass
class Opened:
    """A page as a user sees it, with what it asked the network for and what it complained of."""

    page: Any
    requests: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


@pytest.fixture
def open_page(browser: Any) -> Iterator[Any]:
    contexts = []

    def opening(url: str, **context: Any) -> Opened:
        ctx = browser.new_context(**context)
        contexts.append(ctx)
        page = ctx.new_page()
        seen = Opened(page)
        page.on("request", lambda r: seen.requests.append(r.url))
        page.on("console", lambda m: seen.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: seen.errors.append(str(e)))
        page.goto(url)
        page.wait_for_load_state("load")
        return seen

    yield opening
    for ctx in contexts:
        ctx.close()
