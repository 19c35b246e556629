"""The linearised loop against python-control, built independently from the same block diagram.

design/linear.py keeps its own polynomial arithmetic (a figure in ~40 ms, which the tuner evaluates
hundreds of times; python-control takes ~200 ms and ~1-3 s to import): python-control's c2d,
feedback, stability_margins and step_response are the oracle that it computes the same loop.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rrsea_bench.analysis.metrics import DEG
from rrsea_bench.control.filters import Differentiator, differentiator_coefficients
from rrsea_bench.design.linear import LoopModel, _gain_margin_db, _phase_margin_deg
from rrsea_bench.model.params import load_params

ct = pytest.importorskip("control")

STIFFNESS_NM_PER_DEG = (0.1, 0.3, 0.5, 0.8)


def reference_loop(m: LoopModel, k: float) -> tuple[object, object]:
    """(L at the motor input, τ_e/τ_d), from the block diagram in python-control's own terms."""
    dt, g = m.dt_s, m.gains
    plant = ct.tf(ct.c2d(ct.ss([[0.0, 1.0], [-k / m.inertia, -m.damping / m.inertia]],
                               [[0.0], [1.0 / m.inertia]], [[1.0, 0.0]], [[0.0]]), dt, "zoh"))
    if m.delay_ticks:
        plant = plant * ct.tf([1.0], [1.0] + [0.0] * m.delay_ticks, dt)
    integrator = ct.tf([dt], [1.0, -1.0], dt)       # the sum of the previous ticks' errors
    velocity_pi = g.kpv + g.kiv * integrator
    torque_pi = k * (g.kpt + g.kit * integrator)
    a, b = differentiator_coefficients(g.velocity_filter_hz, dt)
    differentiator = ct.tf([b, -b], [1.0, -a], dt)
    loop = plant * velocity_pi * (differentiator + torque_pi)
    closed = ct.feedback(ct.feedback(plant * velocity_pi, differentiator) * torque_pi, 1)
    return loop, closed


@pytest.mark.parametrize("k_nm_per_deg", STIFFNESS_NM_PER_DEG)
def test_the_loop_its_poles_and_its_figures_are_python_controls(k_nm_per_deg: float) -> None:
    m = LoopModel(load_params("high"))
    k = k_nm_per_deg / DEG
    loop, closed = reference_loop(m, k)
    f = m.grid_hz()
    z = np.exp(2j * math.pi * f * m.dt_s)
    ours = m.responses(k, f)
    # The same rational functions on the unit circle (to 1e-5: python-control multiplies them
    # out into degree-6 polynomials, which lose digits next to the integrators' pole at z = 1).
    assert np.max(np.abs(ours.loop - loop(z)) / np.abs(loop(z))) < 1e-5
    assert np.max(np.abs(ours.closed - closed(z))) < 1e-6
    # Poles: python-control keeps the velocity PI's integrator and the differentiator's zero at
    # z = 1 uncancelled; every other pole is ours.
    theirs = np.array(closed.poles())
    theirs = theirs[np.abs(theirs - 1.0) > 1e-6]
    assert np.sort_complex(np.round(m.poles(k), 6)) == pytest.approx(np.sort_complex(np.round(theirs, 6)),
                                                                      abs=1e-5)
    figures = m.figures(k)
    gm, pm, _, _, _, _ = ct.stability_margins(loop, returnall=True)
    upward = [g for g in np.atleast_1d(gm) if g > 1.0]  # how far the gains may grow (ours)
    if figures.stable:
        # 2000 log-spaced points and interpolation between them: within 0.01 dB and 0.05°.
        assert figures.gain_margin_db == pytest.approx(20 * math.log10(min(upward)), abs=0.01)
    assert figures.phase_margin_deg == pytest.approx(min(np.atleast_1d(pm)), abs=0.05)
    if figures.stable:
        ticks = round(1.0 / m.dt_s)
        y = np.ravel(ct.step_response(closed, np.arange(ticks) * m.dt_s).outputs)
        assert figures.overshoot_pct == pytest.approx((y.max() / y[-1] - 1.0) * 100.0, abs=1e-6)


def test_margins_are_read_between_grid_points_and_unbounded_without_a_crossing() -> None:
    """L = 0.5·e^{-jθ} on a coarse grid: the real axis is crossed at θ = 180° between two points
    (GM exactly 2, 6.02 dB); stopped at 170° it is never crossed (no limit: inf, not a cap).
    L = 2·e^{-jθ}·... crosses |L| = 1 where the magnitude falls through it, at 150° of lag."""
    theta = np.radians(np.arange(0.0, 200.0, 7.0))  # 175° and 182° are grid points, 180° is not
    assert _gain_margin_db(0.5 * np.exp(-1j * theta)) == pytest.approx(20 * math.log10(2.0), abs=1e-9)
    assert _gain_margin_db(0.5 * np.exp(-1j * theta[theta < np.radians(170.0)])) == math.inf
    lag = np.radians(np.linspace(100.0, 200.0, 11))        # every 10°
    magnitude = np.exp(-np.linspace(-1.0, 1.0, 11) * 2.5)   # |L| = 1 exactly half way, at 150°
    assert _phase_margin_deg(magnitude * np.exp(-1j * lag)) == pytest.approx(30.0, abs=1e-9)


def test_the_controller_runs_the_differentiator_the_model_has() -> None:
    """One discretisation: Differentiator's response to a ramp is b·(z-1)/(z-a)'s."""
    dt, cutoff = 1e-3, 150.0
    d = Differentiator(cutoff, dt)
    x = np.arange(200) * 0.01
    out = [d.update(float(v)) for v in x]
    a, b = differentiator_coefficients(cutoff, dt)
    _, expected = ct.forced_response(ct.tf([b, -b], [1.0, -a], dt), np.arange(200) * dt, x)
    assert out == pytest.approx(np.ravel(expected), abs=1e-12)
    assert out[-1] == pytest.approx(0.01 / dt, rel=1e-6)  # a ramp's slope, once the filter settled
