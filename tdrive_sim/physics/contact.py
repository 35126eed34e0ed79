"""The wheel on the tube wall: a radial-spring rubber wheel against a polygonal wall profile.

`FlatWallContact` (one continuous wall) and `SteppedWallContact` (flat stretches joined by faces at
`step_angle`) give, for a wheel centre at (x, y), the elastic `ContactForce`: its magnitude and
direction, the rubber's largest compression (what the embedment sensor reads) and the share of the
force off one flat stretch (the step share). The rubber is a bed of springs along the wheel's radii
with the density k_r = E* R / sqrt(2), so a flat wall gives the paper's Hertz law (eq. 8); each
straight segment's integral has a closed form, so the force is exact for the polygon, with no ray
sampling and no ripple as the wheel rolls.

The model, why it was chosen, its closed forms and how close it is to eq. 8: docs/model.md,
"The radial-spring contact".
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import NamedTuple

SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class Segment:
    """A straight piece of wall from (xa, ya) to (xb, yb), left to right, with the wall beyond it
    (away from the wheel) on the side of its normal (nx, ny)."""

    xa: float
    ya: float
    xb: float
    yb: float
    nx: float
    ny: float
    is_flat: bool


class ContactForce(NamedTuple):
    """The elastic contact force on the wheel and what the sensors and friction laws need of it."""

    normal_force: float
    """|F|, magnitude of the elastic (spring-bed) force (N)."""
    sin_beta: float
    cos_beta: float
    """Direction of the force's reaction, from the wheel centre towards the wall: (sin b, cos b)."""
    penetration: float
    """Largest compression of the rubber (m): what the displacement sensor reads."""
    step_fraction: float
    """Share of the force not carried by one flat stretch of wall: 0 on a continuous wall."""


NO_CONTACT = ContactForce(0.0, 0.0, 1.0, 0.0, 0.0)


class FlatWallContact:
    """One continuous wall at y = 0: the closed form of a single infinite segment."""

    def __init__(self, radius: float, contact_modulus: float):
        self.radius = radius
        self.spring_density = contact_modulus * radius / SQRT2

    def evaluate(self, x: float, y: float) -> ContactForce:
        depth = y  # the undeformed wheel top sits at y; the wall at 0
        if depth <= 0.0:
            return NO_CONTACT
        radius = self.radius
        # a centre on or past the wall would be a wheel crushed flat: keep the window below 90 degrees so
        # the force stays finite (about 2 k_r R, far beyond any load) and the state can recover
        h = max(radius - depth, 1e-6 * radius)
        window = math.acos(h / radius)
        force = 2.0 * self.spring_density * (radius * math.sin(window) - h * window)
        return ContactForce(force, 0.0, 1.0, depth, 0.0)


FILLET_CHORDS = 8
"""Straight chords that draw a rounded foot: the arc's sagitta is then under 0.2 % of its radius."""


class SteppedWallContact:
    """A wall of flat stretches joined by step faces inclined at `step_angle` to the axis, each face's
    foot (the convex corner the wheel rolls over onto the next stretch) rounded to `fillet_radius`."""

    def __init__(self, radius: float, contact_modulus: float, edges: tuple[float, ...], step_height: float,
                 step_angle: float, fillet_radius: float = 0.0):
        self.radius = radius
        self.spring_density = contact_modulus * radius / SQRT2
        self.segments = self._profile(edges, step_height, step_angle, fillet_radius)
        # segments are ordered along x: the wheel reaches those ending after x - R and starting before x + R
        self._ends = [segment.xb for segment in self.segments]
        # what `evaluate` needs of each segment, in a tuple (the inner loop of the plant's right-hand side)
        self._constants = [(s.xa, s.ya, s.xb, s.yb, s.nx, s.ny, s.is_flat, s.xa if math.isfinite(s.xa) else s.xb,
                            math.atan2(s.nx, s.ny), math.isfinite(s.xa), math.isfinite(s.xb)) for s in self.segments]

    @staticmethod
    def _profile(edges, step_height, step_angle, fillet_radius=0.0) -> list[Segment]:
        sin_a, cos_a = math.sin(step_angle), math.cos(step_angle)
        run = step_height * cos_a / sin_a  # axial length of each face
        # The fillet is tangent to the face and to the next stretch, a tangent length r tan(a / 2) from the
        # sharp foot; a radius the face cannot hold rounds the whole face (the tangent length is capped).
        tangent = min(fillet_radius * math.tan(0.5 * step_angle), step_height / sin_a)
        fillet = tangent / math.tan(0.5 * step_angle)
        segments, x, level = [], -math.inf, 0.0
        for edge in edges:
            foot_x, foot_y = edge + run, level - step_height
            segments.append(Segment(x, level, edge, level, 0.0, 1.0, True))
            # the face down to where the fillet begins (to the foot itself when sharp), then the arc
            start = (foot_x - tangent * cos_a, foot_y + tangent * sin_a)
            segments.append(Segment(edge, level, *start, sin_a, cos_a, False))
            if tangent > 0.0:
                # about a centre a radius above the fillet's end on the next stretch, from the face's
                # direction to the axis', in chords (each chord's normal points into the wall)
                centre_x, centre_y = foot_x + tangent, foot_y + fillet
                points = [(centre_x + fillet * math.cos(theta), centre_y + fillet * math.sin(theta))
                          for theta in (-0.5 * math.pi - step_angle * (1.0 - k / FILLET_CHORDS)
                                        for k in range(FILLET_CHORDS + 1))]
                points[0], points[-1] = start, (foot_x + tangent, foot_y)
                for (xa, ya), (xb, yb) in zip(points, points[1:]):
                    length = math.hypot(xb - xa, yb - ya)
                    segments.append(Segment(xa, ya, xb, yb, (ya - yb) / length, (xb - xa) / length, False))
            x = foot_x + tangent
            level = foot_y
        segments.append(Segment(x, level, math.inf, level, 0.0, 1.0, True))
        return segments

    def evaluate(self, x: float, y: float) -> ContactForce:
        # Each segment in reach adds the closed-form integral over the rays that hit it first
        # (docs/model.md, "The radial-spring contact"). The profile is ordered along x and its heights
        # fall step by step, so the rays' angles grow along it - except across a face seen from behind
        # (the centre past the face's line, below the next stretch): such a face is hidden, and the
        # stretch before it is cut at the angle of the face's lower corner, beyond which the rays meet
        # the next stretch first.
        # A centre past a flat stretch's line would be a wheel crushed flat: the window is kept below
        # 90 degrees there so the force stays finite and the state can recover. This is the plant's
        # hottest code, written out: `b if b > a else a` is max(a, b), `b if b < a else a` min(a, b).
        radius = self.radius
        cx, cy = x, y - radius
        reach = cx + radius
        floor = 1e-6 * radius
        atan2, hypot, sin, cos, log = math.atan2, math.hypot, math.sin, math.cos, math.log
        total_x = total_y = deepest = largest_flat = total_magnitude = 0.0
        constants = self._constants
        count = len(constants)
        for index in range(bisect.bisect_left(self._ends, cx - radius), count):
            xa, ya, xb, yb, nx, ny, is_flat, anchor_x, beta, finite_a, finite_b = constants[index]
            if xa > reach:
                break
            h = (anchor_x - cx) * nx + (ya - cy) * ny
            if h >= radius or (h <= 0.0 and not is_flat):
                continue  # out of reach, or a face seen from behind (hidden)
            if floor > h:
                h = floor
            half_window = math.acos(h / radius)
            lo, hi = beta - half_window, beta + half_window
            if finite_a:
                edge = atan2(xa - cx, ya - cy)
                if edge > lo:
                    lo = edge
            if finite_b:
                edge = atan2(xb - cx, yb - cy)
                if edge < hi:
                    hi = edge
            if index + 1 < count:
                _, nya, nxb, nyb, nnx, nny, next_flat, next_anchor = constants[index + 1][:8]
                if not next_flat and (next_anchor - cx) * nnx + (nya - cy) * nny <= 0.0:
                    edge = atan2(nxb - cx, nyb - cy)  # the hidden face's lower corner
                    if edge < hi:
                        hi = edge
            if hi <= lo:
                continue
            a, b = lo - beta, hi - beta
            along_normal = radius * (sin(b) - sin(a)) - h * (b - a)
            along_tangent = -radius * (cos(b) - cos(a)) + h * (log(cos(b)) - log(cos(a)))
            fx = along_normal * nx + along_tangent * ny
            fy = along_normal * ny + along_tangent * -nx
            if a <= 0.0 <= b:
                depth = radius - h
            elif a > 0.0:
                depth = radius - hypot(xa - cx, ya - cy)
            else:
                depth = radius - hypot(xb - cx, yb - cy)
            if 0.0 > depth:
                depth = 0.0
            total_x += fx
            total_y += fy
            if depth > deepest:
                deepest = depth
            magnitude = hypot(fx, fy)
            total_magnitude += magnitude
            if is_flat and magnitude > largest_flat:
                largest_flat = magnitude
        force = hypot(total_x, total_y)
        if force <= 0.0:
            return NO_CONTACT
        k = self.spring_density
        return ContactForce(k * force, total_x / force, total_y / force, deepest,
                            1.0 - largest_flat / total_magnitude)

    def wall_height(self, x: float) -> float:
        """Height of the wall at axial position x (for plots and tests)."""
        for segment in self.segments:
            if segment.xa <= x <= segment.xb:
                if not math.isfinite(segment.xa) or not math.isfinite(segment.xb) or segment.xb == segment.xa:
                    return segment.ya
                return segment.ya + (segment.yb - segment.ya) * (x - segment.xa) / (segment.xb - segment.xa)
        return self.segments[-1].ya
