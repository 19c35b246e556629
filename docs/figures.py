"""Make the README's pictures from real runs.

    python docs/figures.py [--out DIR] [--only NAME]   # default: every picture, into docs/img

- torque_deflection_high.png: quasi_static on the simulated `high` configuration, as the run drew it;
- zwidth.png: `run impedance_range --controller scheduled` on high, medium and low, the Z-width
  maps overlaid as the command drew them (180 runs: some 15 s on two cores).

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


FIGURES = {"torque_deflection": torque_deflection, "zwidth": zwidth}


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
