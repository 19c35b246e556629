"""The README is a front page whose links hold: every relative link of README.md and docs/*.md
names a file that exists, and the README's picture is made again by the script it names."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def relative_links(page: Path) -> list[str]:
    return [m for m in LINK.findall(page.read_text()) if not re.match(r"[a-z]+:", m)]


def test_every_relative_link_of_the_readme_and_the_docs_names_a_file_that_exists() -> None:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    broken = [f"{page.relative_to(ROOT)} → {link}" for page in pages for link in relative_links(page)
              if not (page.parent / link).exists()]
    assert broken == []
    front = relative_links(ROOT / "README.md")
    # What the front page promises to lead to.
    for page in ("docs/bench.md", "docs/workflow.md", "docs/sweeps.md", "docs/paper-profile.md",
                 "docs/log-format.md", "docs/img/torque_deflection_high.png"):
        assert page in front, page


def test_the_link_check_sees_a_broken_link(tmp_path: Path) -> None:
    page = tmp_path / "p.md"
    page.write_text("[a](there.md) [b](https://example.org) [c](#here) [d](p.md#x)")
    assert relative_links(page) == ["there.md", "p.md"]


def test_the_readmes_picture_is_made_from_a_real_run_by_the_script_it_names(tmp_path: Path) -> None:
    """The quasi-static picture is made again here; the Z-width one (`--only zwidth`, 180 runs) is
    the command tests/sweep/test_zwidth.py runs on a smaller grid, and is shipped."""
    readme = (ROOT / "README.md").read_text()
    assert "python docs/figures.py" in readme and "python docs/figures.py --only zwidth" in readme
    assert (ROOT / "docs" / "img" / "zwidth.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = subprocess.run([sys.executable, str(ROOT / "docs" / "figures.py"), "--out", str(tmp_path),
                          "--only", "torque_deflection"],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path,
                         env={**os.environ, "MPLBACKEND": "Agg"})
    assert out.returncode == 0, out.stderr
    made = tmp_path / "torque_deflection_high.png"
    assert made.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    shipped = (ROOT / "docs" / "img" / "torque_deflection_high.png").read_bytes()
    assert shipped[:8] == b"\x89PNG\r\n\x1a\n" and 0.5 < len(made.read_bytes()) / len(shipped) < 2
