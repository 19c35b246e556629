"""The command line starts without what only some commands need (issue 16 goes further)."""

from __future__ import annotations

import json
import subprocess
import sys

HEAVY = ("rerun", "sqlalchemy", "scipy.optimize", "rrsea_bench.tuning", "rrsea_bench.calibration",
         "rrsea_bench.dashboard")


def test_importing_the_cli_loads_no_dashboard_database_tuner_or_optimiser() -> None:
    code = f"import json, sys, rrsea_bench.cli; print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert json.loads(out) == []
