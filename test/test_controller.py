"""The preload control law (pure): targets from the model, the inverse equilibrium, limits, safety."""
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tdrive_control.controller import ControlInput, ControllerParams, ControlStatus, PreloadController
from tdrive_control.model.equilibrium import radial_preload
from tdrive_control.model.regimes import Regime

NOMINAL_ARM = ControllerParams().arm_angle_nominal + 0.02


def sample(t, regime=Regime.STEADY_ROLLING, preload=30.0, x=0.0, v=5.5e-3, arm=NOMINAL_ARM, d=3e-3):
    return ControlInput(t, regime, x, v, arm, d, preload)


def test_steady_target_carries_the_demand_with_the_margin():
    c = PreloadController(ControllerParams(adapt=False))  # the model's law alone (the engagement hold aside)
    target, _ = c.preload_target(Regime.STEADY_ROLLING, 5.5e-3, 0.0)
    demand = c.demand(target, 5.5e-3)
    available = c.mu(Regime.STEADY_ROLLING, target, 5.5e-3) * target
    assert available == pytest.approx(c.params.traction_margin * demand, rel=1e-5)


def test_a_step_needs_more_preload_than_a_flat_and_a_steeper_reaction_more_still():
    c = PreloadController(ControllerParams(adapt=False))
    flat, _ = c.preload_target(Regime.STEADY_ROLLING, 5.5e-3, 0.0)
    gentle, _ = c.preload_target(Regime.TRANSITIONAL_ROLLING, 5.5e-3, math.radians(4.0))
    steep, _ = c.preload_target(Regime.TRANSITIONAL_ROLLING, 5.5e-3, math.radians(12.0))
    assert flat < gentle < steep


def test_jam_limit_caps_the_step_target_by_the_drive_torque_down_to_the_floor_margin():
    beta = math.radians(14.0)
    for torque_max in (0.7, 0.45):
        params = dataclasses.replace(ControllerParams(), motor_torque_max=torque_max, adapt=False)
        c = PreloadController(params)
        target, note = c.preload_target(Regime.TRANSITIONAL_ROLLING, 5.5e-3, beta)
        assert note is ControlStatus.LIMITED_JAM
        torque = (c.demand(target, 5.5e-3) + target * math.sin(beta)) / math.cos(beta) * params.wheel_radius
        carried = target * (c.mu(Regime.TRANSITIONAL_ROLLING, target, 5.5e-3) * math.cos(beta) - math.sin(beta))
        limit = params.motor_torque_max / params.jam_margin
        floor = params.slip_floor_margin * c.demand(target, 5.5e-3)
        # the torque limit binds, or where it would leave less than the floor, the target carries the
        # demand with slip_floor_margin
        assert (torque == pytest.approx(limit, rel=1e-6) and carried >= floor) or \
            (torque > limit and carried == pytest.approx(floor, rel=2e-3))  # the cache rounds speed


def test_demand_falls_by_the_stage_load_ratio_after_each_transition():
    c = PreloadController()
    before = c.demand(30.0, 0.0)
    c.update(sample(0.000, Regime.TRANSITIONAL_ROLLING, x=0.010))
    c.update(sample(0.001, Regime.STEADY_ROLLING, x=0.011))  # fell back: no stage gained
    assert c.stage_index == 0
    c.update(sample(0.002, Regime.TRANSITIONAL_ROLLING, x=0.011))
    c.update(sample(0.003, Regime.STEADY_ROLLING, x=0.011 + c.params.step_transit))  # got over the step
    assert c.stage_index == 1
    p = c.params
    assert before - c.demand(30.0, 0.0) == pytest.approx(p.load * p.load_share * (1 - p.stage_load_ratio))


def test_the_feedforward_thrust_gives_the_target_through_the_models_equilibrium():
    c = PreloadController(dataclasses.replace(ControllerParams(), feedback_gain=0.0))
    out = c.update(sample(0.0, preload=float('nan')))
    assert out.status.held
    out = c.update(sample(0.001))
    p = c.params
    alpha = p.thrust_angle + NOMINAL_ARM - p.arm_angle_nominal
    hub = c.pivot_height + p.arm_length * math.sin(NOMINAL_ARM)
    f_t = p.return_preload + p.return_stiffness * (hub - p.hub_retracted)
    mobilised = c.demand(out.preload_target, 5.5e-3) / out.preload_target
    back = radial_preload(thrust=out.thrust, alpha=alpha, mu=mobilised, f_t=f_t, f_gz=p.hub_mass * p.gravity)
    assert back == pytest.approx(out.preload_target, rel=1e-9)


def test_non_finite_and_stale_readings_hold_the_last_thrust():
    c = PreloadController()
    first = c.update(sample(0.0)).thrust
    for bad in (sample(0.001, preload=float('nan')), sample(0.001, v=float('inf'))):
        out = c.update(bad)
        assert out.thrust == first and out.status is ControlStatus.HELD_BAD_READING
    stale = c.update(sample(0.002), now=0.002 + 2 * c.params.stale_timeout)
    assert stale.thrust == first and stale.status is ControlStatus.HELD_STALE


def test_an_arm_angle_outside_the_model_holds_instead_of_raising():
    c = PreloadController()
    first = c.update(sample(0.0)).thrust
    out = c.update(sample(0.001, arm=0.2))  # alpha = 15 deg + 0.2 rad - 30 deg < 0
    assert out.thrust == first and out.status is ControlStatus.HELD_OUTSIDE_MODEL and 'alpha' in out.detail


def test_rate_limit_holds_for_a_repeated_stamp():
    c = PreloadController()
    c.update(sample(0.0, preload=30.0))
    before = c.thrust
    out = c.update(sample(0.0, preload=0.0))  # same stamp, a large error: no time to change
    assert out.thrust == before


def test_the_target_rises_at_once_and_falls_at_the_release_rate():
    c = PreloadController(dataclasses.replace(ControllerParams(), preload_release_rate_max=100.0, adapt=False))
    rolling = c.update(sample(0.0)).preload_target
    over_step = c.update(sample(0.001, Regime.TRANSITIONAL_ROLLING, x=0.0)).preload_target
    peak = c.update(sample(0.011, Regime.TRANSITIONAL_ROLLING, x=0.0105)).preload_target  # mid-step: beta largest
    assert peak > over_step > rolling, 'more grip as the reaction leans back: at once'
    # back on the same tube (short of half the step's transit, so the stage and its load stay)
    after = [c.update(sample(0.011 + k * 1e-3, x=0.005)).preload_target for k in range(1, 301)]
    falling = [t for t in after if t > rolling + 1e-9]
    assert 100 < len(falling) < 250
    assert np.allclose(np.diff([peak] + falling), -0.1), 'then down by 100 N/s'
    assert after[-1] == pytest.approx(rolling, rel=1e-3), 'back to the rolling target once released'


def test_a_jam_limit_lowers_the_target_at_once():
    params = dataclasses.replace(ControllerParams(), preload_release_rate_max=0.01, motor_torque_max=0.55,
                                 slip_floor_margin=1.0, adapt=False)  # the floor under the static preload
    c = PreloadController(params)
    static = c.update(sample(0.0, Regime.STATIC, v=0.0)).preload_target
    c.update(sample(0.001, Regime.TRANSITIONAL_ROLLING, x=0.0))
    out = c.update(sample(0.011, Regime.TRANSITIONAL_ROLLING, x=0.0105))
    assert out.status is ControlStatus.LIMITED_JAM
    assert out.preload_target < static - 1.0  # not held up by the 0.01 N/s release


def test_integral_does_not_wind_up_while_the_thrust_is_pinned():
    c = PreloadController(dataclasses.replace(ControllerParams(), thrust_max=30.0))
    for k in range(500):  # the rate limit reaches thrust_max within 0.3 s; the error stays
        c.update(sample(k * 1e-3, preload=1.0, d=1e-3))
    pinned = c.integral
    for k in range(500, 700):
        c.update(sample(k * 1e-3, preload=1.0, d=1e-3))
    assert c.thrust == c.params.thrust_max
    assert abs(c.integral - pinned) < 1e-9


def test_a_slip_after_rolling_raises_every_target_and_it_relaxes_back():
    # the release rate out of the way: the sliding target falls back to the boosted rolling one at once;
    # the model alone (what a slip teaches the estimate is the next test's)
    c = PreloadController(dataclasses.replace(ControllerParams(), preload_release_rate_max=1e6, adapt=False))
    c.update(sample(0.000))
    base = c.update(sample(0.001)).preload_target
    c.update(sample(0.002, Regime.SLIDING))
    assert c.boost == pytest.approx(c.params.slip_boost)
    boosted = c.update(sample(0.003)).preload_target
    assert boosted == pytest.approx(base * c.params.slip_boost, rel=1e-4)  # less 1 ms of relaxation
    c.update(sample(0.003 + 5 * c.params.slip_boost_decay))
    assert c.boost < 1.0 + 0.01 * (c.params.slip_boost - 1.0)


def test_a_slip_teaches_the_friction_it_could_not_carry_and_a_lasting_one_raises_the_preload_on():
    c = PreloadController()
    c.update(sample(0.000))
    c.update(sample(0.001, Regime.SLIDING, preload=30.0))
    demand = c.traction_demand()
    implied = demand / 30.0 / c.model_mu(Regime.SLIDING, 30.0, 0.0)  # it slid
    assert c.params.friction_ratio_min < implied < c.params.friction_prior  # lower than believed: learned
    assert c.estimate.friction_ratio == pytest.approx(implied)
    first = c.boost
    for k in range(2, 202):  # 0.2 s more of sliding
        c.update(sample(k * 1e-3, Regime.SLIDING, preload=30.0))
    assert c.boost == pytest.approx(first * c.params.slip_boost, rel=0.02)


def test_a_slip_teaches_what_the_observer_saw_carried_when_it_exceeds_the_believed_demand(monkeypatch):
    """A load heavier than the controller was told: the contact carried what the equilibrium observer
    read (low-passed), so the friction it lacked is that over the preload, not the believed demand's
    (which would call the device's friction lower than it is); and it carried it sliding, so the
    belief is the device's friction over the model's sliding coefficient."""
    c = PreloadController()
    carried = 1.4 * c.traction_demand()
    monkeypatch.setattr(c, 'observed_traction', lambda _sample: carried)
    for k in range(3000):  # 3 s of rolling: six filter times
        c.update(sample(k * 1e-3))
    c.update(sample(3.0, Regime.SLIDING, preload=30.0))
    mu = c.model_mu(Regime.SLIDING, 30.0, 0.0)
    assert mu < 0.9 * c.model_mu(Regime.STEADY_ROLLING, 30.0, 0.0)  # the distinction matters
    assert c.estimate.friction_ratio == pytest.approx(carried / 30.0 / mu, rel=0.01)
    assert c.estimate.friction_ratio > 1.3 * c.traction_demand() / 30.0 / mu


def test_the_engagement_preload_is_held_until_the_device_has_shown_its_friction():
    params = ControllerParams(engage_preload=45.0, preload_release_rate_max=1e6)
    c = PreloadController(params)
    model = PreloadController(dataclasses.replace(params, adapt=False))
    rolling, _ = model.preload_target(Regime.STEADY_ROLLING, 5.5e-3, 0.0)
    assert rolling < params.engage_preload
    held = [c.update(sample(k * 1e-3)).preload_target for k in range(int(params.engage_hold_time * 1e3))]
    assert held[-1] == params.engage_preload  # no estimate read yet, not rolled long enough
    after = c.update(sample(params.engage_hold_time + 0.01)).preload_target
    assert after == pytest.approx(rolling, rel=1e-3)  # rolled steadily for engage_hold_time: released


def test_break_away_is_not_a_slip():
    c = PreloadController()
    c.update(sample(0.0, Regime.STATIC, v=0.0))
    c.update(sample(0.001, Regime.SLIDING))
    assert c.boost == 1.0


@settings(max_examples=60, deadline=None)
@given(regime=st.sampled_from(list(Regime)), preload=st.floats(-100.0, 500.0), speed=st.floats(-1.0, 1.0),
       arm=st.floats(0.3, 1.2), embedment=st.floats(-0.01, 0.05), x=st.floats(-1.0, 1.0))
def test_every_command_is_finite_and_within_the_thrust_range(regime, preload, speed, arm, embedment, x):
    c = PreloadController()
    for k in range(3):
        out = c.update(ControlInput(k * 1e-3, regime, x, speed, arm, embedment, preload))
        assert math.isfinite(out.thrust) and 0.0 <= out.thrust <= c.params.thrust_max


def test_run_time_parameter_change_keeps_the_loop_state():
    c = PreloadController()
    for k in range(5):
        c.update(sample(k * 1e-3))
    thrust, integral = c.thrust, c.integral
    c.set_params(dataclasses.replace(c.params, traction_margin=3.0))
    assert (c.thrust, c.integral) == (thrust, integral)
    higher, _ = c.preload_target(Regime.STEADY_ROLLING, 5.5e-3, 0.0)
    c.set_params(dataclasses.replace(c.params, traction_margin=2.0))
    lower, _ = c.preload_target(Regime.STEADY_ROLLING, 5.5e-3, 0.0)
    assert higher > lower  # the remembered roots were dropped with the old parameters


def test_running_back_is_a_slip_even_while_the_wheel_rolls_with_the_carriage():
    c = PreloadController()
    c.update(sample(0.000))
    c.update(sample(0.001, Regime.STEADY_ROLLING, v=-0.05))  # sliding back down a step, the wheel rolling
    assert c.boost == pytest.approx(c.params.slip_boost)
    c.update(sample(0.002, Regime.STEADY_ROLLING, v=-0.05))  # the same slip: counted once
    assert c.boost == pytest.approx(c.params.slip_boost, rel=1e-3)


@settings(max_examples=100, deadline=None)
@given(regime=st.sampled_from(list(Regime)), preload=st.floats(0.0, 200.0), speed=st.floats(-0.05, 0.05))
def test_the_controllers_scalar_coefficient_is_the_models_law(regime, preload, speed):
    from tdrive_control.model.friction import friction_coefficient_at_preload
    c = PreloadController()
    expected = float(friction_coefficient_at_preload(regime, preload=max(preload, 1e-3), contact=c.contact,
                                                     rubber=c.rubber, speed=speed, slip_speed=speed))
    assert c.model_mu(regime, preload, speed) == pytest.approx(expected, rel=1e-12, abs=1e-300)


def test_a_wheel_turning_under_a_standing_carriage_is_a_slip_past_the_stall_travel():
    """The drive turns the wheel (2 mm/s at its surface) while the carriage stands: the contact's creep
    takes the first stall_slip_travel, beyond it the grip is short and the preload goes up."""
    params = ControllerParams()
    c = PreloadController(params)
    surface = 2e-3
    dt = 1e-3
    stall_time = params.stall_slip_travel / surface
    boosts = []
    for k in range(int(1.5 * stall_time / dt)):
        t = k * dt
        wheel = surface / params.wheel_radius
        c.update(ControlInput(t, Regime.STEADY_ROLLING, 0.0, 0.0, NOMINAL_ARM, 3e-3, 30.0, wheel))
        boosts.append((t, c.boost))
    assert all(b == 1.0 for t, b in boosts if t < 0.95 * stall_time)
    assert boosts[-1][1] > params.slip_boost  # counted, and raised on while it lasts
    standing = PreloadController(params)  # the same time with the wheel still: no slip
    for k in range(int(1.5 * stall_time / dt)):
        standing.update(ControlInput(k * dt, Regime.STATIC, 0.0, 0.0, NOMINAL_ARM, 3e-3, 30.0, 0.0))
    assert standing.boost == 1.0
