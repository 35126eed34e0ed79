"""The device estimate (tdrive_control/estimator.py) and the controller's use of it."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st

from tdrive_control.controller import ControlInput, ControllerParams, ControlStatus, PreloadController
from tdrive_control.estimator import (DeviceEstimator, EstimateSource, EstimatorSettings, creep_excess,
                                      utilisation_from_excess)
from tdrive_control.model.regimes import Regime

SIGMA = EstimatorSettings().relaxation_length


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 1.0))
def test_the_creep_excess_inverts(utilisation):
    assert utilisation_from_excess(creep_excess(utilisation)) == pytest.approx(utilisation, abs=1e-6)


def test_the_creep_excess_is_eq_33_at_rest_and_three_at_saturation():
    assert creep_excess(0.0) == 1.0 and creep_excess(1.0) == pytest.approx(3.0)
    assert creep_excess(0.5) > creep_excess(0.2) > 1.0  # the law bends as the adhesion zone shrinks


def steady_device(estimator, mu_device, mu_model, traction, force=60.0, stiffness=200.0, speed=5e-3, seconds=12.0,
                  dt=1e-3, steady=True, demand=None):
    """Steady rolling on a device whose creep follows eq. 31-32 with its own friction mu_device: first
    the rolling that builds the contact's deflection (the detector's regime not yet steady), then
    `seconds` of it as `steady` says; the model expects `demand` (default: the traction carried)."""
    x = traction / (mu_device * force)
    creep = creep_excess(x) * traction / stiffness
    n = int(seconds / dt)
    for k in range(2 * n):
        estimator.update(k * dt, steady and k >= n, speed, creep * speed, force, traction, stiffness, mu_model,
                         traction if demand is None else demand)
    return 2 * n * dt


@pytest.mark.parametrize('ratio', [0.6, 0.7, 0.8])
def test_the_friction_ratio_is_learned_from_the_creep(ratio):
    """Utilisations 0.85 to 0.64: the creep law bends enough there for 3 % (the creep read to 0.1 %)."""
    estimator = DeviceEstimator()
    end = steady_device(estimator, mu_device=ratio * 1.0, mu_model=1.0, traction=14.9 * 1.2, force=35.0, demand=14.9)
    estimate = estimator.estimate(end)
    assert estimate.friction_source is EstimateSource.ESTIMATED
    assert estimate.friction_ratio == pytest.approx(ratio, rel=0.03)
    assert estimate.demand_ratio == pytest.approx(1.2, rel=0.01)  # the traction carried over the model's 14.9 N


def test_the_estimate_is_bounded_and_falls_back_to_the_model_when_stale():
    settings = EstimatorSettings(lifetime=5.0)
    estimator = DeviceEstimator(settings)
    end = steady_device(estimator, mu_device=0.2, mu_model=1.0, traction=6.0, force=40.0)
    assert estimator.estimate(end).friction_ratio == settings.friction_ratio_min  # 0.2 believed as 0.5 at most
    stale = estimator.estimate(end + settings.lifetime + 0.1)
    assert (stale.friction_ratio, stale.demand_ratio, stale.friction_source) == \
        (settings.friction_prior, 1.0, EstimateSource.MODEL)


def test_nothing_is_learned_off_steady_rolling_or_from_bad_readings():
    estimator = DeviceEstimator()
    end = steady_device(estimator, mu_device=0.6, mu_model=1.0, traction=14.9, steady=False)
    estimator.update(end, True, 5e-3, math.nan, 30.0, 14.9, 200.0, 1.0, 14.9)
    estimate = estimator.estimate(end)
    assert estimate.friction_source is EstimateSource.MODEL
    assert estimate.friction_ratio == EstimatorSettings().friction_prior
    assert estimator.refused == 1


def test_a_creep_in_the_linear_law_raises_the_friction_only_to_the_bound_it_proves():
    """Far from its limit the creep law is nearly linear: the friction does not show, but a utilisation
    below min_utilisation proves at least F_x / (min_utilisation F_N): the belief rises to that, no more."""
    settings = EstimatorSettings(friction_prior=0.3, friction_ratio_min=0.3)
    estimator = DeviceEstimator(settings)
    end = steady_device(estimator, mu_device=20.0, mu_model=1.0, traction=14.9)
    bound = 14.9 / (settings.min_utilisation * 60.0)  # the traction is the model's demand here
    assert settings.friction_prior < bound < 20.0
    assert estimator.estimate(end).friction_ratio == pytest.approx(bound, rel=0.01)


def creeping(estimator, excess, seconds, start=0.0, traction=14.9, observed=None, force=30.0, stiffness=200.0,
             mu_model=1.0, speed=5e-3, dt=1e-3):
    """`seconds` of steady rolling from `start` at a creep of `excess` times F_x / C (the law allows 1 to 3)."""
    slip = excess * traction / stiffness * speed
    n = int(round(seconds / dt))
    for k in range(n):
        estimator.update(start + k * dt, True, speed, slip, force, traction if observed is None else observed,
                         stiffness, mu_model, traction)
    return start + n * dt


def test_a_creep_of_full_sliding_bounds_the_friction_at_once():
    """Beyond the law's full-sliding creep (3 F_x / C) the contact is at the end of its grip: the belief
    drops within a few saturation_filter_time to the friction that carries F_x at this preload, once
    per crossing; a creep short of it (0.97 of the grip) teaches nothing before the slow estimate."""
    settings = EstimatorSettings()
    estimator = DeviceEstimator(settings)
    end = creeping(estimator, creep_excess(0.97), settings.settle_time + 0.5, force=25.0)
    assert estimator.grip_limits == 0 and estimator.estimate(end).friction_ratio == settings.friction_prior
    end = creeping(estimator, 3.3, 5 * settings.saturation_filter_time, start=end, force=25.0)
    estimate = estimator.estimate(end)
    assert estimate.grip_limits == 1 and estimate.friction_source is EstimateSource.ESTIMATED
    assert estimate.friction_ratio == pytest.approx(14.9 / 25.0, rel=1e-6)
    creeping(estimator, 3.3, 1.0, start=end, force=25.0)  # the same crossing: no second limit
    assert estimator.grip_limits == 1


def test_the_grip_limit_waits_out_a_regime_change_and_reads_the_observed_traction():
    """Just after the detector's steady rolling begins (within settle_time) the creep is a step's or the
    start's; after it, the creep is read against the observer's traction where it reads more than the
    model's: a heavier load than told explains a creep of 3.5 times the believed demand's (2.6 times
    the observed 20 N's), and only beyond 3 times the observed traction's is the grip at its end."""
    settings = EstimatorSettings()
    estimator = DeviceEstimator(settings)
    end = creeping(estimator, 4.5, 0.8 * settings.settle_time, observed=20.0)
    assert estimator.grip_limits == 0
    end = creeping(estimator, 3.5, settings.settle_time, start=end, observed=20.0)
    assert estimator.grip_limits == 0
    end = creeping(estimator, 4.5, 5 * settings.saturation_filter_time, start=end, observed=20.0)
    assert estimator.grip_limits == 1
    assert estimator.estimate(end).friction_ratio == pytest.approx(20.0 / 30.0, rel=0.02)


def rolling_sample(t, preload=30.0, modulus=math.nan, regime=Regime.STEADY_ROLLING):
    return ControlInput(t, regime, 0.01 + 5e-3 * t, 5e-3, 30 * math.pi / 180 + 0.02, 0.003, preload,
                        5.2e-3 / 0.025, modulus)


def test_the_controller_computes_with_the_identified_modulus_within_its_bounds():
    params = ControllerParams()
    for identified, used in ((1.2e6, 1.2e6), (math.nan, params.contact_modulus),
                             (params.contact_modulus * 10.0, params.contact_modulus)):
        controller = PreloadController(params)
        command = controller.update(rolling_sample(0.0, modulus=identified))
        assert command.contact_modulus == pytest.approx(used)
    # a stiffer device: higher pressure at the same preload, less friction by the model's law, more preload
    soft, stiff = PreloadController(params), PreloadController(params)
    assert stiff.update(rolling_sample(0.0, modulus=1.3e6)).preload_target > \
        soft.update(rolling_sample(0.0)).preload_target


def test_without_adaptation_the_controller_is_the_model_alone():
    params = ControllerParams()
    fixed = PreloadController(ControllerParams(adapt=False)).update(rolling_sample(0.0, modulus=1.3e6))
    adaptive = PreloadController(params).update(rolling_sample(0.0))
    cautious = PreloadController(ControllerParams(friction_prior=0.6, engage_preload=0.0)).update(rolling_sample(0.0))
    assert fixed.contact_modulus == params.contact_modulus
    assert fixed.status in (ControlStatus.OK, ControlStatus.LIMITED_ACTUATOR)
    assert fixed.preload_target < params.engage_preload == adaptive.preload_target  # no engagement hold
    assert cautious.preload_target > fixed.preload_target  # a cautious prior asks for more


def test_the_controller_raises_its_preload_where_the_creep_shows_the_end_of_the_grip():
    """A release on a device short of grip: the slip ratio climbs past the law's full-sliding creep
    while the carriage still rolls forward. The belief drops before any slip and the target rises;
    the same run at a creep of half the grip keeps the model's friction and its target."""
    def run(excess):
        controller = PreloadController(ControllerParams(engage_preload=0.0))
        dt, v, preload = 2e-3, 5e-3, 30.0
        stiffness = controller.creep_stiffness(preload)
        slip_ratio = excess * controller.traction_demand() / stiffness
        surface = v * (2.0 + slip_ratio) / (2.0 - slip_ratio)  # (surface - v) / ((surface + v) / 2)
        commands = [controller.update(ControlInput(k * dt, Regime.STEADY_ROLLING, 0.01 + v * k * dt, v,
                                                   30 * math.pi / 180 + 0.02, 0.003, preload, surface / 0.025))
                    for k in range(int(2.0 / dt))]
        return commands[0], commands[-1]

    first, last = run(creep_excess(0.5))
    assert last.estimate.grip_limits == 0 and last.estimate.friction_ratio == 1.0
    assert last.preload_target == pytest.approx(first.preload_target, rel=0.02)
    first, last = run(3.3)  # beyond the law's 3 F_x / C
    assert last.estimate.grip_limits == 1 and last.estimate.friction_ratio < 1.0
    assert last.preload_target > 1.2 * first.preload_target
