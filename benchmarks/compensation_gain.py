"""What `run --compensation` gains: the paper profile's three configurations, each measured by
`plan datasheet` on the simulator, then transparent mode and sine tracking run with the unit's
calibration.toml without and with the feed-forward (and with the Coulomb part fed forward too).

    python benchmarks/compensation_gain.py            # about a minute on two cores

Prints, per configuration, the transparent-mode RMS interaction torque (spring estimate and
sensor) and the sine-tracking RMS error, and the change in %. Every figure is a run's metric.
Then where the uncompensated transparent residual's power lies: below 2 Hz (the person's motion,
where friction and cogging act), in the 6-14 Hz tremor band, and elsewhere (from its log).
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params, with_compensation
from rrsea_bench.protocol import load_protocol
from rrsea_bench.records.datasheet import write_datasheet
from rrsea_bench.result import RunRecord
from rrsea_bench.runner import run_protocol
from rrsea_bench.sweep.plan import load_plan, run_plan

FIGURES = (("phri_transparent", "rms_torque_error_nm"), ("phri_transparent", "sensor_rms_torque_error_nm"),
           ("sine_tracking", "rms_error_nm"))


def band_shares(mcap: Path, after_s: float = 5.0) -> dict[str, float]:
    """The residual torque's power (spring estimate, its mean removed) by band, in %."""
    s = load_run(mcap).samples
    s = s[s.t_s > after_s]
    x = s.tau_model_nm.to_numpy() - s.tau_model_nm.mean()
    power = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(len(x), float(np.median(np.diff(s.t_s.to_numpy()))))
    bands = {"< 2 Hz": (0.0, 2.0), "2-6 Hz": (2.0, 6.0), "6-14 Hz": (6.0, 14.0), "> 14 Hz": (14.0, np.inf)}
    total = float(power.sum())
    return {name: 100.0 * float(power[(f >= lo) & (f < hi)].sum()) / total
            for name, (lo, hi) in bands.items()}


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        shares: dict[str, dict[str, float]] = {}
        print(f"{'configuration':14} {'figure':44} {'without':>9} {'with':>9} {'change':>8} {'+Coulomb':>9}")
        for config in ("paper-high", "paper-medium", "paper-low"):
            base = load_params(config)
            # The datasheet's steps compensation reads (its 15-minute thermal step not among them).
            measured = load_plan("datasheet").only("torque_constant", "drag", "cogging")
            result = run_plan(measured, base, "sim", root / config,
                              record=RunRecord(f"SN-{config}"))
            write_datasheet(result, base)
            calibrated = load_params(root / config / "calibration.toml")
            on = with_compensation(calibrated)
            full_friction = dataclasses.replace(on.compensation, coulomb_fraction=1.0)
            coulomb = dataclasses.replace(on, compensation=full_friction)
            runs = {}
            for protocol in {p for p, _ in FIGURES}:
                for label, params in (("without", calibrated), ("with", on), ("coulomb", coulomb)):
                    out = root / f"{config}-{protocol}-{label}"
                    runs[protocol, label] = run_protocol(load_protocol(protocol), params, "sim", out,
                                                         plots=False).metrics
            shares[config] = band_shares(root / f"{config}-phri_transparent-without" / "run.mcap")
            for protocol, metric in FIGURES:
                before, after, full = (runs[protocol, label][metric]
                                       for label in ("without", "with", "coulomb"))
                print(f"{config:14} {protocol + '.' + metric:44} {before:9.4f} {after:9.4f} "
                      f"{100 * (after / before - 1):+7.1f}% {full:9.4f}")
        print("\nthe uncompensated transparent residual's power by band (after the first 5 s):")
        for config, share in shares.items():
            print(f"{config:14} " + "  ".join(f"{band} {pct:5.1f} %" for band, pct in share.items()))


if __name__ == "__main__":
    main()
