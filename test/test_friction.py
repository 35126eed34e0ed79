"""Friction laws of each regime (eq. 3, 15, 31-34, 40, 42-47)."""
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tdrive_control.model import friction as fr
from tdrive_control.model.contact import HertzContact
from tdrive_control.model.regimes import REGIMES, Regime

RUBBER = fr.RubberModel()
CONTACT = HertzContact(e_star=RUBBER.e_star)
PRELOADS = np.linspace(20.0, 60.0, 41)


def mu_at(regime, preload, speed=6e-3):
    return fr.friction_coefficient_at_preload(regime, preload=preload, contact=CONTACT, rubber=RUBBER,
                                              speed=speed, slip_speed=speed)


def test_static_law_at_reference_pressure_is_mu0():
    assert fr.mu_static(RUBBER.reference_pressure, RUBBER) == pytest.approx(0.41)
    # eq. 3: eight times the pressure halves the coefficient.
    assert fr.mu_static(8 * RUBBER.reference_pressure, RUBBER) == pytest.approx(0.205)


def test_zener_limits():
    g_inf = RUBBER.shear_modulus
    assert g_inf == pytest.approx(RUBBER.e_star / 4)  # eq. 12 at nu = 0.5
    storage, loss = RUBBER.complex_shear_modulus(np.array([0.0, 1e9]))
    assert storage[0] == pytest.approx(g_inf) and loss[0] == 0.0
    assert storage[1] == pytest.approx(g_inf * RUBBER.modulus_ratio, rel=1e-6)
    # The loss modulus peaks at w tau = 1 with half the modulus step.
    _, peak = RUBBER.complex_shear_modulus(1.0 / RUBBER.relaxation_time)
    assert peak == pytest.approx(g_inf * (RUBBER.modulus_ratio - 1) / 2)


def test_rolling_resistance_eq40():
    # 3/4 * 6 mm/s * 0.05 s / 25 mm = 0.009
    assert fr.mu_rolling_resistance(6e-3, RUBBER, 0.025) == pytest.approx(0.009)


@settings(max_examples=60)
@given(scale=st.floats(0.01, 100.0), pressure=st.floats(1e3, 1e6), speed=st.floats(0.0, 0.1),
       time_scale=st.floats(0.1, 10.0))
def test_every_coefficient_is_dimensionless(scale, pressure, speed, time_scale):
    # Change the units of stress by `scale` and of time by `time_scale`: a dimensionless law gives the
    # same coefficient. A term that hides a unit (as eq. 15 and 42 do as printed) would not.
    scaled = dataclasses.replace(RUBBER, e_star=RUBBER.e_star * scale, loss_modulus=RUBBER.loss_modulus * scale,
                                 reference_pressure=RUBBER.reference_pressure * scale,
                                 relaxation_time=RUBBER.relaxation_time * time_scale)
    for regime in REGIMES:
        base = fr.friction_coefficient(regime, pressure=pressure, speed=speed, slip_speed=speed, rubber=RUBBER)
        other = fr.friction_coefficient(regime, pressure=pressure * scale, speed=speed / time_scale,
                                        slip_speed=speed / time_scale, rubber=scaled)
        assert other == pytest.approx(base, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize('regime', [Regime.STATIC, Regime.SLIDING, Regime.STEADY_ROLLING,
                                    Regime.TRANSITIONAL_ROLLING])
def test_combined_coefficients_grow_with_preload(regime):
    # The paper's finding (Fig. 11, 23): nonlinear growth with the radial preload.
    mu = mu_at(regime, PRELOADS)
    assert np.all(np.diff(mu) > 0)
    assert not np.allclose(np.diff(mu), np.diff(mu)[0], rtol=1e-3)  # not linear


def test_regime_ordering_at_equal_preload():
    # Experiment (Fig. 22): friction in steady rolling > transitional rolling > sliding.
    steady, transitional, sliding = (mu_at(r, PRELOADS) for r in
                                     (Regime.STEADY_ROLLING, Regime.TRANSITIONAL_ROLLING, Regime.SLIDING))
    assert np.all(steady > transitional) and np.all(transitional > sliding)
    assert np.all(mu_at(Regime.UNLOADED, PRELOADS) == 0.0)


def test_eq34_reading_is_proportional_to_the_static_law():
    p = np.array([5e4, 1.3e5, 4e5])
    assert np.allclose(fr.mu_elastic_rolling(p, RUBBER), 1.2 * fr.mu_static(p, RUBBER))


TRACTION = dict(mu=0.8, normal_force=35.0, half_width=9e-3, rubber=RUBBER)


def test_traction_creep_slope_at_zero_is_eq33():
    h = 1e-9
    slope = (fr.traction_from_creep(h, **TRACTION) - fr.traction_from_creep(-h, **TRACTION)) / (2 * h)
    expected = -32 * RUBBER.shear_modulus * 9e-3 ** 2 / (4 - 3 * RUBBER.poisson)
    assert slope == pytest.approx(expected, rel=1e-6)


def test_traction_saturates_at_mu_fn_and_is_odd():
    saturation = fr.creep_saturation(0.8, 35.0, 9e-3, RUBBER)
    creep = np.array([-10 * saturation, -saturation, 0.0, saturation, 10 * saturation])
    traction = fr.traction_from_creep(creep, **TRACTION)
    assert traction == pytest.approx([28.0, 28.0, 0.0, -28.0, -28.0])


@given(used=st.floats(-1.0, 1.0))
def test_creep_inverts_traction(used):
    traction = used * 0.8 * 35.0
    creep = fr.creep_from_traction(traction, **TRACTION)
    assert fr.traction_from_creep(creep, **TRACTION) == pytest.approx(traction, rel=1e-9, abs=1e-9)


def test_traction_beyond_the_limit_has_no_creep():
    with pytest.raises(ValueError, match='mu \\* normal_force'):
        fr.creep_from_traction(30.0, **TRACTION)


def test_no_contact_no_traction():
    assert fr.traction_from_creep(0.1, mu=0.8, normal_force=0.0, half_width=0.0, rubber=RUBBER) == 0.0


def test_bad_rubber_constants_are_rejected():
    with pytest.raises(ValueError, match='relaxation_time'):
        fr.RubberModel(relaxation_time=float('nan'))
    with pytest.raises(ValueError, match='poisson'):
        fr.RubberModel(poisson=0.7)


REGIME_ORDER = (Regime.STATIC, Regime.SLIDING, Regime.STEADY_ROLLING, Regime.TRANSITIONAL_ROLLING)


@settings(max_examples=300, deadline=None)
@given(pressure_share=st.one_of(st.floats(0.0, 1e-3), st.floats(1e-3, 1e2)), speed=st.floats(-0.1, 0.1),
       slip=st.floats(-1.0, 1.0), e_star=st.floats(1e5, 1e8), tau=st.floats(1e-5, 1.0),
       ratio=st.floats(1.0, 50.0), exponent=st.floats(0.0, 1.0),
       weights=st.tuples(st.floats(0.0, 3.0), st.floats(0.0, 3.0)))
def test_the_scalar_law_equals_the_vectorized_reference(pressure_share, speed, slip, e_star, tau, ratio, exponent,
                                                        weights):
    """`FrictionLaw` (the plant's and the detector's) is eq. 44-47 as the vectorized functions give
    them, for any rubber, any form of the static law, and pressures down to zero (below the floor)."""
    rubber = fr.RubberModel(e_star=e_star, relaxation_time=tau, modulus_ratio=ratio, static_exponent=exponent,
                            k_adhesion=2.46 * weights[0], k_hysteresis=15.0 * weights[1])
    pressure = pressure_share * rubber.reference_pressure
    ours = fr.FrictionLaw(rubber, 0.025).coefficients(pressure, speed, slip)
    for regime, got in zip(REGIME_ORDER, ours):
        expected = float(fr.friction_coefficient(regime, pressure=pressure, speed=speed, slip_speed=slip,
                                                 rubber=rubber, radius=0.025))
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-300)


def test_a_steeper_static_law_changes_the_form_not_the_reference_point():
    """The form option: at p_ref every exponent gives mu0; above it a larger exponent gives less."""
    steep = dataclasses.replace(RUBBER, static_exponent=0.45)
    assert fr.mu_static(RUBBER.reference_pressure, steep) == pytest.approx(RUBBER.mu0)
    high = 4.0 * RUBBER.reference_pressure
    assert fr.mu_static(high, steep) < 0.9 * fr.mu_static(high, RUBBER)


def test_the_operating_point_is_far_above_the_reference_pressure():
    """docs/model.md, "The constants": Table 1's stage 2 preload (38.6 N) presses at 139 kPa, 25 p_ref,
    where the static term has fallen from mu0 = 0.41 to 0.14 and hysteresis carries eq. 44 to 0.99."""
    pressure = float(CONTACT.mean_pressure_at_force(38.6421))
    assert pressure == pytest.approx(138.6e3, rel=1e-3)
    assert pressure / RUBBER.reference_pressure == pytest.approx(25.2, rel=1e-2)
    assert float(fr.mu_static(pressure, RUBBER)) == pytest.approx(0.140, abs=1e-3)
    assert float(fr.friction_coefficient(Regime.STATIC, pressure=pressure, rubber=RUBBER)) == pytest.approx(
        0.991, abs=1e-3)
