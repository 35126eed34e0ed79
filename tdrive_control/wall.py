"""The wall under the wheel as the sensors show it, and where the wheel passes a step's foot.

The hub's radial height is ``arm_length sin(theta)`` (theta the arm angle, up to a constant) and the
rubber is compressed by the embedment d at its deepest point, so ``arm_length sin(theta) - d`` is the
height of the wall's nearest point under the wheel (`wall_height`), up to the same constant. On a flat
stretch it stays put. Rolling over a step's foot (the convex corner onto the next, narrower stretch)
the deepest point stays at the corner, at the compressed radius r = R - d from the wheel's centre, so
the wall height follows a circle down to the next stretch's level:

    wall = wall_1 + r - sqrt(r^2 - delta^2),    delta = the travel still to go to the foot,

level at the foot itself. Its slope s = -d(wall)/dx over a window of travel is exact at the window's
centre for this nearly parabolic arc, and gives the travel to the foot from there:
``delta = r s / sqrt(1 + s^2)``. `FootTracker` fits that slope by least squares over a trailing
window and reports the foot once the wheel has reached it. Pure Python, no rclpy: docs/detector.md,
"The step's foot".
"""
from __future__ import annotations

import math
from collections import deque


def wall_height(arm_length: float, arm_angle: float, embedment: float) -> float:
    """Height of the wall's nearest point under the wheel, up to a constant (m)."""
    return arm_length * math.sin(arm_angle) - embedment


class FootTracker:
    """The foot of one step from the wall height over the travel (module docstring).

    `start` at the step's approach, then `update` every sample until it returns the foot's travel
    (m, in the caller's travel coordinate): once the wall has fallen at least `arm_slope` per metre of
    travel (a corner under the wheel, not the noise of a flat wall) and the wheel has reached the
    foot the fit points to. `level` is then the wall height at the foot (the next stretch's).
    """

    def __init__(self, window: float, arm_slope: float):
        self.window = window
        self.arm_slope = arm_slope
        self.start(0.0, 0.0)

    def start(self, travel: float, wall: float) -> None:
        """A new step: the window empties, with its origin at (travel, wall) for precise sums."""
        self._origin = (travel, wall)
        self._points: deque[tuple[float, float]] = deque()
        self._sums = [0.0] * 5  # n, x, x^2, w, x w
        self.armed = False
        self.foot: float | None = None
        self.level = math.nan
        self.slope = 0.0

    def _add(self, x: float, w: float, sign: float) -> None:
        s = self._sums
        s[0] += sign
        s[1] += sign * x
        s[2] += sign * x * x
        s[3] += sign * w
        s[4] += sign * x * w

    def update(self, travel: float, wall: float, radius: float) -> float | None:
        """One sample: the wheel's travel (m), the wall height (m) and the compressed radius R - d (m);
        the foot's travel once passed (the same value on every later call), else None."""
        if self.foot is not None:
            return self.foot
        x, w = travel - self._origin[0], wall - self._origin[1]
        self._points.append((x, w))
        self._add(x, w, 1.0)
        while self._points and self._points[0][0] < x - self.window:
            self._add(*self._points.popleft(), -1.0)
        n, sx, sxx, sw, sxw = self._sums
        span = x - self._points[0][0]  # negative while the wheel runs back: no fit
        variance = n * sxx - sx * sx
        if n < 3 or span < 0.5 * self.window or variance <= 0.0:
            return None
        self.slope = slope = -(n * sxw - sx * sw) / variance
        self.armed |= slope >= self.arm_slope
        if not self.armed:
            return None
        centre = sx / n
        to_foot = radius * max(slope, 0.0) / math.sqrt(1.0 + slope * slope)
        if x < centre + to_foot:
            return None
        self.foot = centre + to_foot + self._origin[0]
        # the fitted line through the arc at the foot, corrected to the arc: a least-squares line through
        # a parabola of curvature 1/r lies var / 2r above it at the window's centre (var the spread of the
        # window's travel) and bends away from it by to_foot^2 / 2r at the foot: the next stretch's level
        spread = sxx / n - centre * centre
        self.level = sw / n - slope * to_foot + (to_foot * to_foot - spread) / (2.0 * radius) + self._origin[1]
        return self.foot
