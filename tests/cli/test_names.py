"""A built-in protocol or plan is named, whatever lies in the folder: `run backlash` beside a run
folder called backlash (as a user's earlier `--out backlash` leaves) runs the protocol."""

from __future__ import annotations

import subprocess
from pathlib import Path

from tests.helpers.readme import CLI


def test_a_protocol_named_like_a_folder_beside_it_is_the_built_in(tmp_path: Path) -> None:
    (tmp_path / "backlash").mkdir()
    (tmp_path / "datasheet").mkdir()
    ran = subprocess.run([CLI, "run", "backlash", "--out", "r", "--catalog", "none", "-q"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert ran.returncode == 0 and (tmp_path / "r" / "metrics.json").exists(), ran.stderr
    # PLAN taken as the built-in's name: the command goes on to the next thing wrong, the --config.
    refused = subprocess.run([CLI, "plan", "datasheet", "--unit", "A", "--config", "nosuch", "--out", "p"],
                             cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "unknown configuration 'nosuch'" in refused.stderr, refused.stderr
