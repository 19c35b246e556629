"""The page of a command of many runs (`run all`, a sweep, a Z-width grid, a plan's datasheet):
its summary.md as a web page, with the verdict on top, every figure carried inline, the rows the
summary marks (beyond 2×, FAIL) marked, and each link to a run's metrics.json turned into one to
that run's report.html where it has one. The summary stays the one text both are made from."""

from __future__ import annotations

import base64
import re
from pathlib import Path
from typing import Any

from markdown_it import MarkdownIt

from rrsea_bench.log.folder import write_atomic
from rrsea_bench.report.page import Page, esc

REPORT_NAME = "report.html"
# A row the summary marks (a figure beyond twice the paper's, a failed one): marked on the page too.
_MARKED = re.compile(r"<tr>((?:(?!</tr>).)*?(?:beyond 2×|does not hold|>FAIL<|FAIL:)(?:(?!</tr>).)*?</tr>)",
                     re.S)


def summary_page(markdown: str, folder: Path, *, verdict: str | None = None, why: str = "",
                 title: str | None = None) -> str:
    """The page of `markdown` (a summary.md in `folder`, whose links and figures are relative to
    it). `verdict`: PASS, FAIL, … shown as the run pages show theirs."""
    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    tokens = md.parse(markdown)
    heading = title
    if tokens and tokens[0].type == "heading_open" and tokens[0].tag == "h1":   # the page's own title
        heading = heading or tokens[1].content
        tokens = tokens[3:]
    for token in tokens:
        for child in token.children or ():
            if child.type == "image":
                child.attrSet("src", _inline_image(folder, str(child.attrGet("src") or "")))
                child.attrSet("class", "figure")
            elif child.type == "link_open":
                child.attrSet("href", _run_page(folder, str(child.attrGet("href") or "")))
    body = md.renderer.render(tokens, md.options, {})
    body = _MARKED.sub(lambda m: f'<tr class="beyond">{m.group(1)}', body)
    page = Page(heading or folder.name)
    if verdict is not None:
        page.add(None, f'<p class="why"><span class="verdict {esc(verdict)}" id="verdict">'
                       f'{esc(verdict)}</span><span id="why">{esc(why)}</span></p>')
    page.add(None, body)
    return page.html(f"rrsea-bench · made from {esc(folder.name)}/summary")


def write_summary_page(markdown: str, folder: Path, **kwargs: Any) -> Path:
    """report.html beside the summary, written whole or not at all (OutputError)."""
    return write_atomic(folder / REPORT_NAME, summary_page(markdown, folder, **kwargs), "--out")


def _inline_image(folder: Path, src: str) -> str:
    path = folder / src
    if src.startswith(("data:", "http:", "https:", "/")) or not path.is_file():
        return src if src.startswith("data:") else ""   # never a request off the page
    kind = "svg+xml" if path.suffix == ".svg" else "png"
    return f"data:image/{kind};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _run_page(folder: Path, href: str) -> str:
    """A run's metrics.json → its report.html, where the run folder has one."""
    if href.endswith("metrics.json") and (folder / href).with_name(REPORT_NAME).is_file():
        return str(Path(href).with_name(REPORT_NAME))
    return href
