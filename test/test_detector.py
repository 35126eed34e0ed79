"""The stage detector (tdrive_control/detector.py): each feature, hysteresis and dwell, the step state
machine, a short closed loop, the threshold classifier's known weaknesses, and the bench's scoring.

Synthetic readings come from `Device`: a wheel on a flat wall with the Hertz law of its own modulus
and the Kelvin-Voigt damping of its own rubber (the plant's contact at the hub, without the plant),
and the sensors' noise levels (tdrive_sim/physics/sensors.py).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from tdrive_control.detector import (MODEL_DAMPING_TIME, DetectorParams, NoiseLevel, Reading, StageDetector,
                                     exit_law_terms)
from tdrive_control.model.contact import HertzContact
from tdrive_control.model.friction import TABLE1_E_STAR
from tdrive_control.model.regimes import Regime
from tdrive_control.parameters import ParameterError, build
from tdrive_sim.baselines import ThresholdClassifier

R = 0.025
DT = 1e-3
K_MODEL = HertzContact(e_star=TABLE1_E_STAR, radius=R).coefficient
NOISE = {'axial_velocity': 20e-6, 'wheel_velocity': 2e-3, 'embedment': 2e-6, 'preload': 0.2, 'arm_angle': 0.2e-3}
PRELOAD = 34.0
ROLL_SPEED, SURFACE_SPEED = 5.5e-3, 6.0e-3  # carriage and wheel surface speed rolling (8 % creep)
ARM_LENGTH, ARM_ANGLE = 0.145, 0.5


class Device:
    """Readings of a wheel pressed on a flat wall: F = k d^1.5 (1 + 1.5 tau d_dot / d) (Kelvin-Voigt)."""

    def __init__(self, modulus_factor=1.0, damping_time=MODEL_DAMPING_TIME, seed=0, noise=True, noise_scale=1.0):
        self.k = K_MODEL * modulus_factor
        self.tau = damping_time
        self.rng = np.random.default_rng(seed)
        self.noise = noise
        self.noise_scale = noise_scale

    def depth(self, force: float) -> float:
        return (force / self.k) ** (2.0 / 3.0)

    def reading(self, t, depth, depth_rate=0.0, axial=0.0, surface=0.0, share=0.0, elastic=None,
                wall=0.0) -> Reading:
        """The sensors at embedment `depth` (m) changing at `depth_rate` (m/s); the elastic force is the
        flat wall's Hertz force of that depth unless given (`elastic`, N: the embedment then differs
        from the flat's, as over a step); `share`: part of the force carried off the flat wall; `wall`:
        the wall's height under the wheel (m, 0 on the first stretch), which sets the arm angle."""
        if depth <= 0.0:
            force = 0.0
        else:
            elastic = self.k * depth ** 1.5 if elastic is None else elastic
            force = elastic * (1.0 + 1.5 * self.tau * depth_rate / depth) / (1.0 - share)
        n = self.noise_scale * self.rng.standard_normal(5) if self.noise else np.zeros(5)
        arm = math.asin(math.sin(ARM_ANGLE) + (wall + depth) / ARM_LENGTH)
        return Reading(t, axial + NOISE['axial_velocity'] * n[0], surface / R + NOISE['wheel_velocity'] * n[1],
                       arm + NOISE['arm_angle'] * n[4], depth + NOISE['embedment'] * n[2],
                       force + NOISE['preload'] * n[3])


def smoothstep(r):
    r = min(max(r, 0.0), 1.0)
    return r * r * (3.0 - 2.0 * r), 6.0 * r * (1.0 - r)


def loading(device: Device, start=0.3, length=0.3, until=0.8, force=PRELOAD):
    """Unloaded until `start`, the preload brought up over `length` at rest, held until `until`."""
    d0 = device.depth(force)
    for k in range(int(round(until / DT))):
        t = k * DT
        s, ds = smoothstep((t - start) / length)
        yield device.reading(t, d0 * s, d0 * ds / length if 0.0 < t - start < length else 0.0)


def rolling(device: Device, start, length, force=PRELOAD, share=lambda t: 0.0, ratio=lambda t: 1.0,
            wall=lambda t: 0.0):
    """Rolling at constant speed and elastic force; `ratio(t)` scales the embedment (rho: the
    embedment over the flat wall's at that force, as over a step), `share(t)` the measured force,
    `wall(t)` the wall's height under the wheel."""
    d0 = device.depth(force)
    for k in range(int(round(length / DT))):
        t = start + k * DT
        rate = d0 * (ratio(t + 0.5 * DT) - ratio(t - 0.5 * DT)) / DT
        yield device.reading(t, d0 * ratio(t), rate, ROLL_SPEED, SURFACE_SPEED, share(t), elastic=force,
                             wall=wall(t))


def run(detector, readings):
    return [detector.update(reading) for reading in readings]


def changes(detections) -> list[tuple[float, Regime]]:
    out = [(detections[0].stamp, detections[0].regime)]
    for d in detections[1:]:
        if d.regime is not out[-1][1]:
            out.append((d.stamp, d.regime))
    return out


# --- features -------------------------------------------------------------------------------------

def test_loading_identifies_the_device_stiffness_and_damping():
    """A rubber 50 % stiffer than the model's with half its damping time: the fit over the loading
    learns both, and with them the embedment ratio reads flat (share ~ 0) while the preload comes up,
    where the raw Hertz reading is off by far more than a step's 3 %."""
    device = Device(modulus_factor=1.5, damping_time=0.05)
    detector = StageDetector()
    detections = run(detector, loading(device))
    assert detector.identified
    # seeds 0-5 identify E* to 0.05-0.15 % and the damping time to 0.5-1.2 %
    assert detector.device_modulus() == pytest.approx(1.5 * TABLE1_E_STAR, rel=0.003)
    assert detector.damping_time == pytest.approx(0.05, rel=0.02)
    late = [d for d in detections if 0.45 <= d.stamp <= 0.8]
    assert max(abs(d.features['step_share']) for d in late) < 0.015
    raw = [1.0 - (d.features['smoothed_embedment']
                  / (detector.ratio * detector.flat_depth(d.features['smoothed_preload']))) ** 1.5 for d in late]
    assert max(raw) > 0.1  # without the Kelvin-Voigt correction the loading would read as a step
    assert {d.regime for d in detections} == {Regime.UNLOADED, Regime.STATIC}


def test_a_quick_preload_change_while_rolling_is_not_a_step():
    """The controller changes the preload within 50 ms (the thrust lag): the damping part of the force
    is corrected for, no step is reported."""
    device = Device()
    detector = StageDetector()
    run(detector, loading(device))
    run(detector, rolling(device, 0.8, 2.0))
    d0, d1 = device.depth(PRELOAD), device.depth(1.4 * PRELOAD)
    readings = []
    for k in range(1000):
        t = 2.8 + k * DT
        s, ds = smoothstep((t - 3.0) / 0.05)
        depth = d0 + (d1 - d0) * s
        rate = (d1 - d0) * ds / 0.05 if 3.0 < t < 3.05 else 0.0
        readings.append(device.reading(t, depth, rate, ROLL_SPEED, SURFACE_SPEED))
    detections = run(detector, readings)
    assert {d.regime for d in detections} == {Regime.STEADY_ROLLING}
    assert max(d.features['step_share'] for d in detections) < 0.02


def test_the_share_off_the_flat_wall_estimates_the_force_on_the_step():
    """The flat carries (1 - share) of the force at its own depth: the feature reads the share."""
    device = Device(noise=False)
    detector = StageDetector()
    run(detector, loading(device))
    run(detector, rolling(device, 0.8, 2.0))
    detections = run(detector, rolling(device, 2.8, 0.3, share=lambda t: 0.02))
    assert detections[-1].features['step_share'] == pytest.approx(0.02, abs=2e-3)
    assert detections[-1].regime is Regime.STEADY_ROLLING  # 2 % is below the truth's 3 %


# --- hysteresis and dwell -------------------------------------------------------------------------

def test_noisy_steady_rolling_never_chatters():
    """Ten seconds of rolling with the sensors' noise: unloaded, static, steady rolling, nothing else."""
    device = Device(seed=3)
    detector = StageDetector()
    detections = run(detector, loading(device)) + run(detector, rolling(device, 0.8, 10.0))
    assert [regime for _, regime in changes(detections)] == [Regime.UNLOADED, Regime.STATIC, Regime.STEADY_ROLLING]
    assert detections[-1].stage == 4 and detector.steps_crossed == 0
    assert min(d.confidence for d in detections[-5000:]) > 0.9


@pytest.mark.parametrize('quantity', ['preload', 'speed'])
def test_a_noisy_slow_threshold_crossing_is_reported_once_but_the_threshold_classifier_chatters(quantity):
    """A preload or a rolling speed creeping through its threshold under the sensors' noise."""
    device = Device(seed=5)
    readings = []
    for k in range(3000):
        t = k * DT
        if quantity == 'preload':  # 0 -> 1.6 N at rest over 3 s
            force = 1.6 * t / 3.0
            readings.append(device.reading(t, device.depth(force) if force > 0 else 0.0))
        else:  # loaded, the wheel speeding up from 0 to 1 mm/s over 3 s with the carriage following
            v = 1e-3 * t / 3.0
            readings.append(device.reading(t, device.depth(PRELOAD), 0.0, 0.92 * v, v))
    published = changes(run(StageDetector(), readings)[100:])  # after the first 0.1 s (the filters' start)
    plain = changes(run(ThresholdClassifier(), readings)[100:])
    assert len(published) == 2  # the initial regime and one change
    assert len(plain) > 10


def test_a_change_is_published_after_the_dwell_and_a_shorter_blip_never():
    params = DetectorParams(filter_time=0.0, dwell_time=0.005)
    device = Device(noise=False)
    d0 = device.depth(30.0)

    def pulse(width):
        return [device.reading(k * DT, d0 if 100 <= k < 100 + width else 0.0) for k in range(200)]

    detections = run(StageDetector(params), pulse(50))
    assert changes(detections)[1] == (pytest.approx(0.105), Regime.STATIC)  # 0.100 s + the 5 ms dwell
    assert all(d.confidence == 0.5 for d in detections[100:105])  # while the new candidate dwells
    assert {d.regime for d in run(StageDetector(params), pulse(4))} == {Regime.UNLOADED}


def test_spin_up_with_the_carriage_held_slides_only_once_the_creep_saturates():
    """The wheel spins up while the carriage stands: the contact's elastic deflection takes up the
    first slip (rolling in place), it slides once the deflection reaches the saturation of eq. 32.
    The threshold classifier calls it a slide as soon as the wheel moves."""
    device = Device(seed=7)
    readings = list(loading(device))
    for k in range(2000):
        t = 0.8 + k * DT
        s, _ = smoothstep((t - 0.8) / 0.2)
        readings.append(device.reading(t, device.depth(PRELOAD), 0.0, 0.0, SURFACE_SPEED * s))
    detector = StageDetector()
    detections = run(detector, readings)
    order = [regime for _, regime in changes(detections)]
    assert order == [Regime.UNLOADED, Regime.STATIC, Regime.STEADY_ROLLING, Regime.SLIDING]
    slide = next(k for k, d in enumerate(detections) if d.regime is Regime.SLIDING)
    travel = sum(max(r.wheel_velocity * R - r.axial_velocity, 0.0) * DT for r in readings[800:slide])
    q_sat = detections[slide].features['saturation_deflection']
    assert travel >= 0.9 * q_sat  # the slip it took: no less than the deflection at saturation
    assert detections[slide].stamp - 0.8 > 0.1  # well after the wheel first turned
    plain = run(ThresholdClassifier(), readings)
    first_move = next(d.stamp for d in plain if d.regime is not Regime.STATIC and d.stamp > 0.8)
    assert next(d for d in plain if d.stamp >= first_move).regime is Regime.SLIDING


# --- the step state machine -------------------------------------------------------------------------

def crossing(t: float) -> float:
    """An embedment-ratio profile like the closed loop's over a step (3.0 s to 7.3 s): the approach
    dips it to 0.88, the edge lifts it to 1.33 at 5.5 s, rolling off it falls back to 1."""
    points = [(3.0, 1.0), (3.8, 0.88), (5.5, 1.33), (7.3, 1.0)]
    return float(np.interp(t, [p[0] for p in points], [p[1] for p in points]))


STEP_HEIGHT, FOOT_TIME = 0.004, 5.8


def step_wall(t: float, radius: float) -> float:
    """The wall's height under the wheel over a step's foot (the module docstring of tdrive_control.wall):
    level until the compressed wheel of radius `radius` touches the foot, then the circle about the
    foot down to the next stretch, reached at FOOT_TIME."""
    to_foot = max((FOOT_TIME - t) * ROLL_SPEED, 0.0)
    touch = math.sqrt(2.0 * radius * STEP_HEIGHT - STEP_HEIGHT ** 2)
    if to_foot >= touch:
        return 0.0
    return -STEP_HEIGHT + radius - math.sqrt(radius * radius - to_foot * to_foot)


def test_a_step_crossing_is_reported_from_the_approach_to_the_exit():
    """Entry where the share reaches 3 %; the foot where the wall under the wheel levels out on the next
    stretch; the exit `step_exit_law` half-widths past the foot, from the features the step showed."""
    device = Device(seed=11)
    detector = StageDetector()
    run(detector, loading(device))
    radius = R - device.depth(PRELOAD)
    detections = run(detector, rolling(device, 0.8, 7.5, ratio=crossing, wall=lambda t: step_wall(t, radius)))
    published = changes([d for d in detections if d.stamp > 1.0])
    assert [regime for _, regime in published] == [Regime.STEADY_ROLLING, Regime.TRANSITIONAL_ROLLING,
                                                   Regime.STEADY_ROLLING]
    # entry where the share off the flat reaches 3 % (rho = 0.97^(2/3) = 0.980), after step_entry_time
    entry = 3.0 + (1.0 - 0.97 ** (2.0 / 3.0)) / 0.12 * 0.8 + DetectorParams().step_entry_time
    assert published[1][0] == pytest.approx(entry, abs=0.04)
    step = detector.step
    # the foot within 0.3 mm of the wall's (the detector's travel starts with the readings, the rolling at
    # 0.8 s), the step's height within 0.1 mm (the arm angle's noise is 29 um of hub height a sample)
    assert step.foot == pytest.approx((FOOT_TIME - 0.8) * ROLL_SPEED, abs=3e-4)
    assert step.height == pytest.approx(STEP_HEIGHT, abs=1e-4)
    terms = exit_law_terms(step.height / step.depth, step.entry_excess, 1.0 - step.approach_low, step.foot_ratio - 1.0)
    half_widths = max(sum(c * x for c, x in zip(DetectorParams().step_exit_law, terms)), 0.0)
    assert step.exit_travel == pytest.approx(half_widths * math.sqrt(R * step.depth))
    leave = 0.8 + (step.foot + step.exit_travel) / ROLL_SPEED
    assert published[2][0] == pytest.approx(leave, abs=0.01)
    assert detector.steps_crossed == 1
    assert detections[-1].stage == 6 and next(d.stage for d in detections if d.stamp > 2.0) == 4
    assert next(d for d in detections if d.stamp > 4.0).stage == 5


def test_the_noise_level_is_the_spread_about_a_moving_mean():
    """White noise of 0.01 on a slow ramp: the spread, not the ramp, to 5 %."""
    rng = np.random.default_rng(3)
    level = NoiseLevel()
    for k in range(5000):
        level.update(5.0 + 0.02 * k * DT + 0.01 * rng.standard_normal(), DT, 1.0)
    assert level.sigma == pytest.approx(0.01, rel=0.05)


def test_noisy_readings_start_no_step_approach():
    """Six times the sensors' noise (a low rate, soft rubber): the share's noise crosses the truth's 3 %,
    so a fixed threshold starts approaches on a flat wall again and again; with the measured noise
    the detector spends under a tenth of that time in them (4 sigma: about one sample in 30,000)."""
    device = Device(seed=21, noise_scale=6.0)
    readings = list(loading(device)) + list(rolling(device, 0.8, 12.0))

    def time_in_steps(params):
        detector = StageDetector(params)
        detections = run(detector, readings)
        return detector, DT * sum(d.regime is Regime.TRANSITIONAL_ROLLING for d in detections)
    fixed, fooled = time_in_steps(build(DetectorParams, {'step_entry_noise': 0.0, 'noise_band': 0.0}))
    measured, spurious = time_in_steps(DetectorParams())
    assert measured.share_noise.sigma == pytest.approx(fixed.share_noise.sigma, rel=0.05)
    assert measured.share_noise.sigma > 0.03 / 4.0  # noise that crosses 3 % at 4 sigma
    assert fooled > 1.0
    assert spurious < 0.1 * fooled


def test_an_approach_without_an_edge_is_abandoned():
    """A dip of the ratio that returns to flat (no edge follows) is not a step: abandoned after
    step_abort_travel near flat, no step counted."""
    device = Device(seed=13)
    detector = StageDetector()
    run(detector, loading(device))

    def dip(t):
        return float(np.interp(t, [3.0, 3.2, 3.4], [1.0, 0.965, 1.0]))
    detections = run(detector, rolling(device, 0.8, 4.0, ratio=dip))
    published = changes([d for d in detections if d.stamp > 1.0])
    assert [regime for _, regime in published] == [Regime.STEADY_ROLLING, Regime.TRANSITIONAL_ROLLING,
                                                   Regime.STEADY_ROLLING]
    travel = (published[2][0] - 3.4) * ROLL_SPEED
    assert travel < 2.0 * DetectorParams().step_abort_travel
    assert detector.steps_crossed == 0 and detections[-1].stage == 4


def test_new_parameters_at_run_time_keep_what_was_learned():
    """set_params (the node's run-time change) rebuilds the model's contact for the new wheel and keeps
    the identification, the regime and the step count."""
    device = Device(modulus_factor=1.3, seed=5)
    detector = StageDetector()
    run(detector, list(loading(device)) + list(rolling(device, 0.8, 1.5)))
    learned = (detector.ratio, detector.damping, detector.regime, detector.steps_crossed, detector.share_noise.sigma)
    assert detector.identified and detector.regime is Regime.STEADY_ROLLING
    detector.set_params(build(DetectorParams, {'wheel_radius': 0.03}))
    assert detector.contact.radius == 0.03 and detector.params.wheel_radius == 0.03
    assert (detector.ratio, detector.damping, detector.regime, detector.steps_crossed,
            detector.share_noise.sigma) == learned


def test_parameters_reject_an_off_threshold_above_its_on_threshold():
    with pytest.raises(ParameterError, match='step_share_off'):
        build(DetectorParams, {'step_share_off': 0.05, 'step_share_on': 0.03})
    with pytest.raises(ParameterError, match='moving_off'):
        build(DetectorParams, {'moving_off': 1e-3})


# --- closed loop --------------------------------------------------------------------------------------

def test_closed_loop_through_the_first_step():
    """9 s of the prototype scene (loading, spin-up, the first step from approach to exit at about
    8 s) with the detector driving the controller. The bound: the full 26 s training runs reach 0.990
    (bench report); the errors are the step's two ends, reported 20-80 ms early, which is 1-1.5 % of
    9000 samples here, so 0.975 holds with margin and is above the issue's 0.97."""
    from tdrive_sim.offline import run_scene
    from tdrive_sim.scene import load_scene
    summary, record = run_scene(load_scene('prototype', ['duration=9']))
    assert summary['regime_accuracy'] >= 0.975
    true_changes = int(np.count_nonzero(np.diff(record.true_regime)))
    assert int(np.count_nonzero(np.diff(record.detected_regime))) == true_changes == 4


def test_the_breakaway_scene_slides_by_design_and_the_detector_sees_it():
    """The shipped open-loop break-away (the paper's stage 3): the preload held low while the drive's
    torque rises. The contact slides for real (the truth), and the detector scores at least 0.97 with
    a recall of at least 0.9 on the sliding samples."""
    from tdrive_sim.offline import run_scene
    from tdrive_sim.scene import load_scene
    summary, record = run_scene(load_scene('breakaway'))
    assert summary['mode'] == 'open-loop'
    sliding = record.true_regime == Regime.SLIDING.index
    assert sliding.sum() / load_scene('breakaway').run.rate > 0.5  # over half a second of true sliding
    assert summary['regime_accuracy'] >= 0.97
    assert np.mean(record.detected_regime[sliding] == Regime.SLIDING.index) >= 0.9
    assert summary['status'] == 'deployed'  # the wheel grips again and rolls off
