"""The spring model against the paper's equations and the numbers SPEC.md checked."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from rrsea_bench.errors import ConfigError
from rrsea_bench.model.params import SpringParams, load_params
from rrsea_bench.model.spring import SpringModel
from tests.helpers.spec_spring import spec_energy_j, spec_stiffness_nm_per_rad, spec_torque_nm

DEG = math.pi / 180.0
CONF1 = SpringParams(configuration=1, pairs=6, stiffness_n_per_m=20000.0, rest_length_m=0.0285,
                     inner_radius_m=0.0245, pretension_m=0.0005, max_extension_m=0.0065,
                     hysteresis_nm=0.1, hysteresis_stiffness_nm_per_rad=40.0)


def model(**changes: object) -> SpringModel:
    return SpringModel.from_params(dataclasses.replace(CONF1, **changes))


def test_reproduces_the_checked_numbers_of_configuration_1() -> None:
    m = model()
    assert m.stiffness_nm_per_rad(0.0) * DEG == pytest.approx(0.0947, abs=5e-5)
    assert m.torque_nm(31.4 * DEG) == pytest.approx(30.43, abs=0.005)
    assert m.stiffness_nm_per_rad(31.4 * DEG) * DEG == pytest.approx(2.17, abs=0.005)


def test_working_space_ends_where_the_spring_reaches_its_extension_limit() -> None:
    m = model()
    lo, hi = m.deflection_limits_rad()
    assert hi / DEG == pytest.approx(31.4, abs=0.01)
    assert lo == pytest.approx(-hi)
    extension = m.spring_lengths_m(hi) - m.rest_length_m
    assert extension.max() == pytest.approx(0.0065, rel=1e-9)


def test_in_working_space_marks_the_deflections_inside_the_limits() -> None:
    m = model()
    inside = m.in_working_space(np.radians([-31.5, -31.3, 0.0, 31.3, 31.5]))
    assert inside.tolist() == [False, True, True, True, False]


def test_offset_shrinks_the_working_space_by_the_offset() -> None:
    hi0 = model().deflection_limits_rad()[1]
    hi10 = model(configuration=2, offset_deg=10.0).deflection_limits_rad()[1]
    assert (hi0 - hi10) / DEG == pytest.approx(10.0)


@pytest.mark.parametrize("changes", [{}, {"configuration": 2, "offset_deg": 10.0},
                                     {"configuration": 2, "offset_deg": 20.0, "pairs": 3},
                                     {"pretension_m": 0.002}])
def test_stiffness_is_the_derivative_of_torque(changes: dict[str, object]) -> None:
    m = model(**changes)
    lo, hi = m.deflection_limits_rad()
    beta = np.linspace(lo, hi, 301)[1:-1]
    h = 1e-6
    numeric = (m.torque_nm(beta + h) - m.torque_nm(beta - h)) / (2 * h)
    np.testing.assert_allclose(m.stiffness_nm_per_rad(beta), numeric, rtol=1e-6, atol=1e-6)


def test_torque_is_odd_and_scalar_path_matches_vector_path() -> None:
    m = model(configuration=2, offset_deg=10.0)
    beta = np.linspace(-0.3, 0.3, 61)
    np.testing.assert_allclose(m.torque_nm(-beta), -m.torque_nm(beta), atol=1e-12)
    np.testing.assert_allclose([m.torque_at(b) for b in beta], m.torque_nm(beta), rtol=1e-12)


def test_forces_follow_hookes_law_and_are_tension_everywhere_in_working_space() -> None:
    m = model(configuration=2, offset_deg=20.0)
    lo, hi = m.deflection_limits_rad()
    forces = m.spring_forces_n(np.linspace(lo, hi, 101))
    assert forces.shape == (101, 12)
    assert forces.min() >= 20000.0 * 0.0005 * 0.999  # never below the minimum pre-tension


def test_configuration_3_with_four_pairs_gives_two_thirds_of_configuration_2() -> None:
    # The paper: configuration 2 gives 1.5x the torque and stiffness of configuration 3.
    c2 = model(configuration=2, offset_deg=15.0, pairs=6)
    c3 = model(configuration=3, offset_deg=15.0, pairs=4)
    beta = np.linspace(-0.2, 0.2, 41)
    np.testing.assert_allclose(c2.torque_nm(beta), 1.5 * c3.torque_nm(beta), rtol=1e-12, atol=1e-12)


def test_named_configurations_order_by_stiffness_at_rest() -> None:
    k0 = {name: SpringModel.from_params(load_params(name).spring).stiffness_nm_per_rad(0.0)
          for name in ("high", "medium", "low")}
    assert k0["high"] < k0["medium"] < k0["low"]
    assert k0["high"] * DEG == pytest.approx(0.0947, abs=5e-5)


def test_inverse_outside_the_range_is_a_clear_error() -> None:
    m = model()
    with pytest.raises(ValueError, match="outside the element's range"):
        m.deflection_rad(31.0)


def test_a_spring_overstretched_at_rest_is_refused() -> None:
    m = model(configuration=2, offset_deg=21.0, pretension_m=0.0039)
    with pytest.raises(ConfigError, match="beyond its extension limit"):
        m.deflection_limits_rad()


def test_a_slack_element_is_refused() -> None:
    with pytest.raises(ConfigError, match="slack"):
        SpringModel(20000.0, 0.0285, 0.0245, 0.0245 + 0.0285 - 1e-4, (0.0, 0.0), 0.0065)


spring_configs = st.builds(
    lambda conf, pairs, pre, phi: dataclasses.replace(
        CONF1, configuration=conf, pairs=min(pairs, 4) if conf == 3 else pairs,
        pretension_m=pre, offset_deg=0.0 if conf == 1 else phi),
    st.sampled_from([1, 2, 3]), st.integers(1, 6), st.floats(0.0005, 0.004),
    st.floats(0.0, 25.0))


def valid_model(p: SpringParams) -> SpringModel:
    """The model of p, or discard the example: not every generated geometry can be built."""
    m = SpringModel.from_params(p)
    try:
        m.deflection_limits_rad()
    except ConfigError:
        assume(False)
    return m


@settings(max_examples=150, deadline=None)
@given(spring_configs, st.floats(0.0, 1.0))
def test_stiffness_is_positive_everywhere_in_the_working_space(p: SpringParams, x: float) -> None:
    m = valid_model(p)
    lo, hi = m.deflection_limits_rad()
    assert m.stiffness_nm_per_rad(lo + x * (hi - lo)) > 0.0


@settings(max_examples=150, deadline=None)
@given(spring_configs, st.floats(0.0, 1.0))
def test_inverse_round_trips(p: SpringParams, x: float) -> None:
    m = valid_model(p)
    lo, hi = m.torque_limits_nm()
    tau = lo + x * (hi - lo)
    beta = m.deflection_rad(tau)
    assert m.torque_nm(beta) == pytest.approx(tau, abs=1e-9)


# -- against SPEC.md's equations written out independently (tests/helpers/spec_spring.py) -------

INDEPENDENT = [CONF1, dataclasses.replace(CONF1, pretension_m=0.002),
               *(load_params(name).spring for name in ("high", "medium", "low"))]


@pytest.mark.parametrize("p", INDEPENDENT, ids=["conf1", "conf1-pre2mm", "high", "medium", "low"])
def test_torque_and_stiffness_match_the_spec_equations_written_out(p: SpringParams) -> None:
    """Tolerance 1e-9 relative on τ_e (both are the same closed form, summed differently) and
    1e-6 on K_eq (against a central difference, truncation ~1e-10): a 1 % scale fails by 10⁴×."""
    m = SpringModel.from_params(p)
    lo, hi = m.deflection_limits_rad()
    for beta in np.linspace(lo, hi, 23)[1:-1]:
        tau = spec_torque_nm(p, float(beta))
        assert m.torque_nm(beta) == pytest.approx(tau, rel=1e-9, abs=1e-12)
        assert m.torque_at(float(beta)) == pytest.approx(tau, rel=1e-9, abs=1e-12)
        assert m.stiffness_nm_per_rad(beta) == pytest.approx(spec_stiffness_nm_per_rad(p, float(beta)),
                                                             rel=1e-6)


@pytest.mark.parametrize("p", INDEPENDENT[2:], ids=["high", "medium", "low"])
def test_torque_and_stiffness_are_the_derivatives_of_the_stored_energy(p: SpringParams) -> None:
    """τ_e = dU/dβ, K_eq = d²U/dβ² with U = Σ ½·k_s·(l_j - l0)²: a second route from the paper's
    spring law (eq. 3) to eq. 4-6. Tolerance: the finite differences' rounding (U ~ 0.3 J, h = 1e-4
    rad: ~1e-8 N·m/rad) and truncation (~1e-8 relative), 1e-5 relative stated."""
    m = SpringModel.from_params(p)
    lo, hi = m.deflection_limits_rad()
    h = 1e-4
    for beta in np.linspace(lo, hi, 15)[1:-1]:
        b = float(beta)
        u_minus, u0, u_plus = (spec_energy_j(p, b + d) for d in (-h, 0.0, h))
        assert m.torque_at(b) == pytest.approx((u_plus - u_minus) / (2 * h), rel=1e-5, abs=1e-6)
        assert m.stiffness_nm_per_rad(b) == pytest.approx((u_plus - 2 * u0 + u_minus) / h**2, rel=1e-5)


def test_zero_offset_shifts_the_curve_and_the_working_space() -> None:
    """A relaxed element measured at β = 0.5° carries τ_e(β - 0.5°) and its limits move with it."""
    p = dataclasses.replace(load_params("medium").spring, zero_offset_deg=0.5)
    m, m0 = SpringModel.from_params(p), SpringModel.from_params(dataclasses.replace(p, zero_offset_deg=0.0))
    for beta in np.radians([-8.0, -0.5, 0.5, 3.0, 12.0]):
        b = float(beta)
        assert m.torque_at(b) == pytest.approx(spec_torque_nm(p, b - 0.5 * DEG), rel=1e-9, abs=1e-12)
        assert m.torque_nm(b) == pytest.approx(m.torque_at(b), rel=1e-12, abs=1e-12)
        expected = spec_stiffness_nm_per_rad(p, b - 0.5 * DEG)
        assert m.stiffness_nm_per_rad(b) == pytest.approx(expected, rel=1e-6)
    shift = np.subtract(m.deflection_limits_rad(), m0.deflection_limits_rad())
    assert shift == pytest.approx([0.5 * DEG] * 2)
    assert m.torque_nm(0.5 * DEG) == pytest.approx(0.0, abs=1e-12)


def test_inverse_and_torque_range_against_the_spec_torque() -> None:
    p = load_params("low").spring
    m = SpringModel.from_params(p)
    lo, hi = m.deflection_limits_rad()
    t_lo, t_hi = m.torque_limits_nm()
    assert (t_lo, t_hi) == pytest.approx((spec_torque_nm(p, lo), spec_torque_nm(p, hi)), rel=1e-9)
    for tau in (-7.0, -0.3, 0.0, 2.5, 9.0):
        beta = float(m.deflection_rad(tau))
        assert spec_torque_nm(p, beta) == pytest.approx(tau, abs=1e-9)
        assert m.stiffness_at_torque(tau) == pytest.approx(spec_stiffness_nm_per_rad(p, beta), rel=1e-6)
    with pytest.raises(ValueError, match="outside the element's range"):
        m.deflection_rad(t_hi * 1.001)
    with pytest.raises(ValueError, match="outside the element's range"):
        m.deflection_rad(t_lo * 1.001)
    assert m.in_working_space(np.array([lo, hi, lo - 1e-9, hi + 1e-9])).tolist() == [True, True, False, False]


def test_spring_lengths_and_forces_against_the_law_of_cosines() -> None:
    p = load_params("medium").spring
    m = SpringModel.from_params(p)
    r1, r2, phi = p.inner_radius_m, p.outer_radius_m, math.radians(p.offset_deg)
    beta = 4.0 * DEG
    lengths = m.spring_lengths_m(beta)
    expected = [math.sqrt(r1**2 + r2**2 - 2 * r1 * r2 * math.cos(beta + s * phi)) for s in (1, -1)] * p.pairs
    assert lengths == pytest.approx(expected, rel=1e-12)
    assert m.spring_forces_n(beta) == pytest.approx([20000.0 * (x - 0.0285) for x in expected], rel=1e-12)


def test_a_pretensioned_offset_element_ends_its_working_space_where_it_softens() -> None:
    """φ = 10°, Δl = 2 mm and a 50 mm extension limit: K_eq reaches zero at ~103° (found by bisection
    on SPEC's equations), long before the extension limit (150°). The working space ends at the
    last point of the model's 4001-point grid from rest that is still stiff: within one grid step."""
    p = dataclasses.replace(CONF1, configuration=2, offset_deg=10.0, pretension_m=0.002, max_extension_m=0.05)
    m = SpringModel.from_params(p)
    soft = brentq(lambda b: spec_stiffness_nm_per_rad(p, b), math.radians(60.0), math.radians(140.0),
                  xtol=1e-12)
    lo, hi = m.deflection_limits_rad()
    r1, r2, l_max = p.inner_radius_m, p.outer_radius_m, p.rest_length_m + p.max_extension_m
    extension_end = math.acos((r1**2 + r2**2 - l_max**2) / (2 * r1 * r2)) - math.radians(10.0)
    step = extension_end / 4000
    assert soft < extension_end - math.radians(40.0)
    assert soft - step < hi < soft and lo == pytest.approx(-hi)
    assert m.stiffness_nm_per_rad(hi) > 0.0


def test_a_slack_element_is_refused_with_the_reason() -> None:
    # Binary-exact radii: r2 - r1 == l0 exactly is slack too (no pre-tension, K_eq(0) = 0).
    slack = r"^spring: r2 - r1 must exceed l0 \(a slack element has K_eq = 0\)$"
    with pytest.raises(ConfigError, match=slack):
        SpringModel(20000.0, 0.125, 0.25, 0.375, (0.0, 0.0), 0.01)
    assert SpringModel(20000.0, 0.125, 0.25, 0.375 + 2**-20, (0.0, 0.0), 0.01).stiffness_nm_per_rad(0.0) > 0


def test_asymmetric_offsets_scalar_and_vector_paths_match_eq_4() -> None:
    """Offsets that are not ± pairs (a hitch mounted off by one tooth): eq. 4 summed spring by spring."""
    offsets = (0.1, 0.1, 0.25, -0.05)
    m = SpringModel(20000.0, 0.0285, 0.0245, 0.0545, offsets, 0.0065)
    r1, r2, l0 = 0.0245, 0.0545, 0.0285
    for beta in (-0.2, -0.05, 0.0, 0.07, 0.15):
        lengths = [math.sqrt(r1**2 + r2**2 - 2 * r1 * r2 * math.cos(beta + phi)) for phi in offsets]
        expected = sum(20000.0 * r1 * r2 * (1 - l0 / length) * math.sin(beta + phi)
                       for phi, length in zip(offsets, lengths, strict=True))
        assert m.torque_at(beta) == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert m.torque_nm(beta) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_inverse_accepts_rounding_at_the_ends_and_refuses_more() -> None:
    m = SpringModel.from_params(load_params("medium").spring)
    lo, hi = m.deflection_limits_rad()
    t_lo, t_hi = m.torque_limits_nm()
    slack = 1e-9 * (t_hi - t_lo)
    assert m.deflection_rad(t_hi) == pytest.approx(hi, abs=1e-12)
    assert m.deflection_rad(t_lo) == pytest.approx(lo, abs=1e-12)
    assert m.deflection_rad(t_hi + 0.5 * slack) == pytest.approx(hi, abs=1e-9)   # rounding: accepted
    assert m.deflection_rad(t_lo - 0.5 * slack) == pytest.approx(lo, abs=1e-9)
    message = rf"^torque outside the element's range \[{t_lo:.3f}, {t_hi:.3f}\] N·m$"
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        m.deflection_rad(t_hi + 2 * slack)
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        m.deflection_rad(np.array([0.0, t_lo - 2 * slack]))
