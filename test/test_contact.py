"""Hertz contact laws (eq. 6-9) and their fit to Table 1."""
import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from tdrive_control.model.contact import HertzContact, fit_table1
from tdrive_control.model.reference import TABLE1


def test_point_law_matches_hand_values():
    # E* = 1 MPa, R = 25 mm, d = 1 mm: F = 4/3 * 1e6 * sqrt(0.025) * 0.001^1.5
    #   = 4/3 * 1e6 * 0.158114 * 3.16228e-5 = 6.6667 N; a = sqrt(0.025 * 0.001) = 5 mm;
    #   p0 = 2/pi * 1e6 * sqrt(0.001/0.025) = 0.63662e6 * 0.2 = 127.32 kPa.
    contact = HertzContact(e_star=1e6, radius=0.025)
    assert contact.force(1e-3) == pytest.approx(6.666667, rel=1e-6)
    assert contact.half_width(1e-3) == pytest.approx(5e-3)
    assert contact.peak_pressure(1e-3) == pytest.approx(127323.95, rel=1e-6)


def test_point_law_agrees_with_eq9_force_forms():
    # Eq. 9 gives p0 and a from the force alone; they must agree with eq. 6-8 from the depth.
    contact = HertzContact(e_star=0.9e6, radius=0.025)
    depth = 3.2e-3
    force = contact.force(depth)
    p0_eq9 = (6 * force * contact.e_star ** 2 / (math.pi ** 3 * contact.radius ** 2)) ** (1 / 3)
    a_eq9 = (3 * force * contact.radius / (4 * contact.e_star)) ** (1 / 3)
    assert contact.peak_pressure(depth) == pytest.approx(p0_eq9, rel=1e-12)
    assert contact.half_width(depth) == pytest.approx(a_eq9, rel=1e-12)
    # The Hertz pressure integrates to the force: 2/3 p0 * pi a^2 = F.
    assert contact.mean_pressure(depth) * contact.area(depth) == pytest.approx(force, rel=1e-12)


def test_line_law_pressure_integrates_to_force():
    contact = HertzContact(e_star=0.5e6, law='line')
    depth = 2e-3
    assert contact.mean_pressure(depth) * contact.area(depth) == pytest.approx(contact.force(depth), rel=1e-12)
    assert contact.stiffness(depth) == pytest.approx(math.pi / 4 * 0.5e6 * 0.028)


@pytest.mark.parametrize('law', ['point', 'line'])
@given(depth=st.floats(0.0, 0.02))
def test_depth_inverts_force(law, depth):
    contact = HertzContact(e_star=0.87e6, law=law)
    assert contact.depth(contact.force(depth)) == pytest.approx(depth, rel=1e-9, abs=1e-15)


def test_stiffness_is_the_derivative_of_force():
    contact = HertzContact(e_star=0.87e6)
    depth, h = 3e-3, 1e-9
    numeric = (contact.force(depth + h) - contact.force(depth - h)) / (2 * h)
    assert contact.stiffness(depth) == pytest.approx(numeric, rel=1e-6)


def test_no_contact_no_force():
    contact = HertzContact(e_star=0.87e6)
    assert np.all(contact.force(np.array([-1e-3, 0.0])) == 0.0)
    assert contact.depth(-5.0) == 0.0


def test_bad_parameters_are_rejected_with_the_name():
    with pytest.raises(ValueError, match='e_star'):
        HertzContact(e_star=-1.0)
    with pytest.raises(ValueError, match='law'):
        HertzContact(e_star=1e6, law='ellipse')


def test_point_fit_reproduces_the_wall_stages_and_flags_stage_5():
    fit = fit_table1('point')
    assert fit.e_star == pytest.approx(0.866e6, rel=2e-3)
    assert set(fit.residuals) == {2, 3, 4, 6}
    assert max(abs(r) for r in fit.residuals.values()) < 0.02
    # docs/model.md, "Hertz contact": rms 1.0 % over the wall stages; stage 5 bears on the step edge and
    # the wall law over-predicts its preload by 21 %.
    assert fit.rms == pytest.approx(0.0099, abs=5e-4)
    assert fit.outlier_residual[5] == pytest.approx(0.214, abs=5e-3)


def test_fit_residuals_are_consistent_with_the_law():
    for law in ('point', 'line', 'free'):
        fit = fit_table1(law)
        for stage, residual in fit.residuals.items():
            row = TABLE1[stage]
            predicted = fit.coefficient * (row.embedment_mm * 1e-3) ** fit.exponent
            assert predicted / row.preload_N - 1 == pytest.approx(residual, abs=1e-12)


def test_free_exponent_is_near_the_point_law():
    # The data support the sphere law's 3/2 better than the line law's 1: a check on the paper's choice.
    free = fit_table1('free')
    assert abs(free.exponent - 1.5) < abs(free.exponent - 1.0)
    assert free.exponent == pytest.approx(1.61, abs=5e-3)
    # docs/model.md's table: the line law's rms is 3.4 %, three times the point law's.
    assert fit_table1('line').rms == pytest.approx(0.0336, abs=5e-4)
    assert fit_table1('line').rms > 3 * fit_table1('point').rms
