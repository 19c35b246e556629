"""The spring model against the paper's equations and the numbers SPEC.md checked."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from rrsea_bench.errors import ConfigError
from rrsea_bench.model import SpringModel
from rrsea_bench.params import SpringParams, load_params

DEG = math.pi / 180.0
CONF1 = SpringParams(configuration=1, pairs=6, stiffness_n_per_m=20000.0, rest_length_m=0.0285,
                     inner_radius_m=0.0245, pretension_m=0.0005, max_extension_m=0.0065)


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
