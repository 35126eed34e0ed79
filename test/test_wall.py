"""The wall under the wheel (tdrive_control/wall.py): the foot of a step from the wall height's slope."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tdrive_control.wall import FootTracker, wall_height

SPEED = 5.5e-3
RADIUS = 0.021  # the compressed radius R - d of a 25 mm wheel 4 mm deep
NOISE = 0.145 * 0.2e-3  # the arm angle's noise as hub height: 29 um a sample


def profile(x: float, foot: float, height: float, face_slope: float = math.inf) -> float:
    """The wall height the sensors show over a step: level, then (for a face of slope `face_slope`
    that the compressed wheel touches before the corner) a straight face, then the circle about the
    foot down to the next stretch, level from `foot` on."""
    to_foot = foot - x
    if to_foot <= 0.0:
        return -height
    if to_foot >= RADIUS and not math.isfinite(face_slope):
        return 0.0  # beyond the wheel's reach: the first stretch
    # the circle about the corner meets the face's line where its slope is the face's
    tangent = RADIUS * face_slope / math.sqrt(1.0 + face_slope ** 2) if math.isfinite(face_slope) else math.inf
    if to_foot <= tangent:
        arc = RADIUS - math.sqrt(RADIUS ** 2 - to_foot ** 2)
    else:
        arc = RADIUS - math.sqrt(RADIUS ** 2 - tangent ** 2) + (to_foot - tangent) * face_slope
    return min(-height + arc, 0.0)


def track(rate: float, foot: float, height: float, seed: int, face_slope: float = math.inf, length: float = 0.03):
    rng = np.random.default_rng(seed)
    tracker = FootTracker(window=0.003, arm_slope=0.1)
    tracker.start(0.0, 0.0)
    dx = SPEED / rate
    for k in range(int(length / dx)):
        x = k * dx
        found = tracker.update(x, profile(x, foot, height, face_slope) + NOISE * rng.standard_normal(), RADIUS)
        if found is not None:
            return tracker, x
    return tracker, None


def test_the_wall_height_is_the_hub_height_less_the_embedment():
    assert wall_height(0.145, math.asin(0.5), 0.004) == pytest.approx(0.145 * 0.5 - 0.004)


@pytest.mark.parametrize('rate', [250.0, 1000.0])
@pytest.mark.parametrize('height', [0.002, 0.006])
def test_the_foot_of_a_corner_is_found_where_the_wall_levels_out(rate, height):
    for seed in range(5):
        tracker, found_at = track(rate, foot=0.02, height=height, seed=seed)
        assert tracker.foot == pytest.approx(0.02, abs=2e-4)
        assert found_at == pytest.approx(0.02, abs=2.5e-4)  # reported as the wheel reaches it
        assert tracker.level == pytest.approx(-height, abs=3e-5)


def test_a_long_shallow_face_is_not_taken_for_the_foot():
    """A 30 degree face the wheel rolls along before the corner: the wall falls straight at tan 30 deg,
    the fit points to a foot still ahead all along it, and finds the real one at the corner."""
    tracker, found_at = track(1000.0, foot=0.025, height=0.006, seed=3, face_slope=math.tan(math.radians(30)))
    assert tracker.foot == pytest.approx(0.025, abs=2.5e-4)


def test_a_flat_noisy_wall_never_arms_the_search():
    tracker, found_at = track(250.0, foot=1.0, height=0.0, seed=1, length=0.05)
    assert found_at is None and not tracker.armed
    assert abs(tracker.slope) < 0.03
