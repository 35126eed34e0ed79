"""The plant's physics (`tdrive_sim.physics`): the radial-spring contact, the friction laws as the
plant evaluates them, the equations of motion, the ROS2 integrator and the energy balance.

The contact tests compare the closed-form segment integrals of `contact.py` with an independent
implementation of the same model written here from its definition (module docstring of
`contact.py`): every ray from the wheel centre at angle psi (from the outward radial direction,
positive towards +x) whose undeformed length R reaches past the wall is compressed by
``delta = R - rho(psi)``, rho the distance to the *first* wall point along the ray, and pushes the
wall with ``k_r delta dpsi`` along the ray, ``k_r = E* R / sqrt(2)``. The ray caster below finds
rho by intersecting the ray with the polygonal wall profile and integrates with scipy's quad.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st
from scipy.integrate import quad, solve_ivp
from scipy.linalg import expm

from tdrive_control.model.contact import HertzContact
from tdrive_control.model.friction import TABLE1_E_STAR
from tdrive_control.model.regimes import Regime
from tdrive_sim.physics import sensors as sensors_module
from tdrive_sim.physics.contact import FlatWallContact, SteppedWallContact
from tdrive_sim.physics.integrators import Ros2
from tdrive_sim.physics.plant import (N_STATES, OMEGA, Q, STATE_NAMES, THRUST, U, V, X, Y,
                                      PlantModel)
from tdrive_sim.physics.sensors import SensorModel, SensorParams
from tdrive_sim.physics.simulator import STATE_SCALES, PlantSimulator
from tdrive_sim.scene import load_scene

R = 0.025
E_STAR = TABLE1_E_STAR
K_R = E_STAR * R / math.sqrt(2.0)  # spring density of the radial-spring bed (N/m per rad)
DEG = math.pi / 180.0
EDGE = 0.025


# --- an independent radial-spring model: ray casting over the wall polyline ------------------------

def wall_polyline(edges, step_height, step_angle, far=10.0):
    """Vertices of the stepped wall, left to right: level 0, then one face per edge down by
    step_height at step_angle to the axis, ending far away on both sides."""
    run = step_height * math.cos(step_angle) / math.sin(step_angle)
    points, level = [(-far, 0.0)], 0.0
    for edge in edges:
        points.append((edge, level))
        points.append((edge + run, level - step_height))
        level -= step_height
    points.append((far, level))
    return points


def first_hit(cx, cy, psi, points):
    """Distance from (cx, cy) along the ray at angle psi to the first wall point (inf if none)."""
    dx, dy = math.sin(psi), math.cos(psi)
    best = math.inf
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        ex, ey = x1 - x0, y1 - y0
        den = -dx * ey + dy * ex
        if den == 0.0:
            continue
        rx, ry = x0 - cx, y0 - cy
        t = (-rx * ey + ry * ex) / den
        s = (dx * ry - dy * rx) / den
        if t > 0.0 and -1e-12 <= s <= 1.0 + 1e-12:
            best = min(best, t)
    return best


def wall_height(x, points):
    """Height of the polyline at x (the wall is a function of x for faces short of vertical)."""
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        if x0 <= x <= x1:
            return y0 if x1 == x0 else y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    return points[-1][1]


def distance_to_wall(cx, cy, points):
    """Euclidean distance from (cx, cy) to the polyline."""
    best = math.inf
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        ex, ey = x1 - x0, y1 - y0
        length2 = ex * ex + ey * ey
        s = 0.0 if length2 == 0.0 else min(max(((cx - x0) * ex + (cy - y0) * ey) / length2, 0.0), 1.0)
        best = min(best, math.hypot(x0 + s * ex - cx, y0 + s * ey - cy))
    return best


def ray_cast_force(x, y, edges, step_height, step_angle, radius=R, spring_density=K_R):
    """(F_x, F_y) the spring bed pushes the wall with, by quadrature over the ray angle."""
    points = wall_polyline(edges, step_height, step_angle)
    cx, cy = x, y - radius

    def delta(psi):
        return max(radius - first_hit(cx, cy, psi, points), 0.0)

    # the integrand is smooth between the angles of the vertices and the angles where a wall line
    # enters or leaves the undeformed wheel: give them to quad as break points
    breaks = [math.atan2(px - cx, py - cy) for px, py in points]
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        ex, ey = x1 - x0, y1 - y0
        length = math.hypot(ex, ey)
        nx, ny = ey / length, -ex / length
        h = (x0 - cx) * nx + (y0 - cy) * ny
        if h < 0.0:
            nx, ny, h = -nx, -ny, -h
        if h < radius:
            normal = math.atan2(nx, ny)
            window = math.acos(h / radius)
            breaks += [normal - window, normal, normal + window]
    breaks = sorted({(b + math.pi) % (2.0 * math.pi) - math.pi for b in breaks})
    options = dict(points=breaks, limit=500, epsabs=1e-14, epsrel=1e-11)
    fx = quad(lambda p: delta(p) * math.sin(p), -math.pi, math.pi, **options)[0]
    fy = quad(lambda p: delta(p) * math.cos(p), -math.pi, math.pi, **options)[0]
    return spring_density * fx, spring_density * fy


def force_vector(c):
    return np.array([c.normal_force * c.sin_beta, c.normal_force * c.cos_beta])


def stepped(step_height=0.004, step_angle=45 * DEG, edges=(EDGE,), radius=R, modulus=E_STAR):
    return SteppedWallContact(radius, modulus, tuple(edges), step_height, step_angle)


# --- radial-spring contact on a flat wall: the Hertz law ----------------------------------------------

def test_flat_wall_matches_hertz_within_one_percent_at_table1_depths():
    flat = FlatWallContact(R, E_STAR)
    hertz = HertzContact(e_star=E_STAR, radius=R)
    for depth in np.linspace(3e-3, 4.5e-3, 16):
        force = flat.evaluate(0.0, depth).normal_force
        assert force == pytest.approx(float(hertz.force(depth)), rel=0.01)


def test_flat_wall_converges_to_hertz_with_the_first_order_correction():
    """Series of the closed form: with eps = d/R and w = acos(1 - eps),
    F = 2 k_r R (sin w - (1 - eps) w) = 2 k_r R (w^3/3 - w^5/30 + ...) and w^2 = 2 eps + eps^2/3 + ...,
    so F / F_Hertz = 1 + eps/20 + O(eps^2). The relative difference must vanish like d/(20 R)."""
    flat = FlatWallContact(R, E_STAR)
    hertz = HertzContact(e_star=E_STAR, radius=R)
    previous = math.inf
    for depth in (1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 1e-6):
        difference = flat.evaluate(0.0, depth).normal_force / float(hertz.force(depth)) - 1.0
        assert 0.0 < difference < previous
        assert difference / (depth / R) == pytest.approx(1.0 / 20.0, rel=0.05)
        previous = difference


def test_flat_wall_without_overlap_has_no_force():
    flat = FlatWallContact(R, E_STAR)
    for y in (0.0, -1e-9, -0.003):
        c = flat.evaluate(0.0, y)
        assert c.normal_force == 0.0 and c.penetration == 0.0


@settings(max_examples=80, deadline=None)
@given(depth=st.floats(1e-7, 8e-3), offset=st.floats(0.0, 1.0), stretch=st.sampled_from([1, 2, 3]),
       where=st.floats(0.0, 1.0))
def test_stepped_wall_far_from_steps_equals_the_flat_wall(depth, offset, stretch, where):
    """Before the first step the stepped wall is the flat wall exactly (the same closed form); on a
    later stretch k, more than R from its ends (nothing else in reach of the undeformed wheel), it
    is the flat wall k step heights lower."""
    edges = (EDGE, EDGE + 0.1, EDGE + 0.2)
    height, angle = 0.004, 30 * DEG
    wall = stepped(height, angle, edges)
    flat = FlatWallContact(R, E_STAR)
    x = EDGE - R - 1e-6 - offset
    a, b = wall.evaluate(x, depth), flat.evaluate(x, depth)
    assert a.normal_force == b.normal_force
    assert (a.sin_beta, a.cos_beta, a.step_fraction) == (0.0, 1.0, 0.0)
    assert a.penetration == pytest.approx(b.penetration, rel=1e-12, abs=1e-16)  # R - (R - y): ulps of R
    # stretch k runs from edge k-1 + run to edge k (or on for ever after the last edge)
    points = wall_polyline(edges, height, angle)
    start = points[2 * stretch][0] + R + 1e-6
    stop = points[2 * stretch + 1][0] - R - 1e-6 if stretch < len(edges) else start + 0.1
    assert stop > start
    x = start + where * (stop - start)
    y = depth - stretch * height
    a, b = wall.evaluate(x, y), flat.evaluate(x, depth)
    assert a.normal_force == pytest.approx(b.normal_force, rel=1e-12)
    assert a.sin_beta == 0.0 and a.step_fraction == 0.0
    assert a.penetration == pytest.approx(depth, rel=1e-9, abs=1e-16)


@pytest.mark.parametrize('angle_deg,height', [(30, 0.004), (45, 0.004), (90, 0.004), (90, 0.02), (10, 0.02)])
def test_force_is_continuous_across_the_step(angle_deg, height):
    """A jump in the force at some x would show as a largest difference between neighbouring samples
    that does not shrink with the spacing; a continuous (Lipschitz) force's largest difference
    shrinks in proportion. Checked along x at three hub heights and along y at three positions."""
    angle = angle_deg * DEG
    run = height / math.tan(angle)
    wall = stepped(height, angle)
    fine = 5e-6
    xs = np.arange(EDGE - R - 1e-3, EDGE + run + R + 1e-3, fine)
    for y in (1e-3, 3.5e-3, 3.5e-3 - height / 2):
        forces = np.array([force_vector(wall.evaluate(x, y)) for x in xs])
        jump_fine = np.max(np.linalg.norm(np.diff(forces, axis=0), axis=1))
        jump_coarse = np.max(np.linalg.norm(np.diff(forces[::10], axis=0), axis=1))
        assert jump_fine < 0.2 * jump_coarse, (y, jump_fine, jump_coarse)
        assert np.all(np.isfinite(forces))
    points = wall_polyline((EDGE,), height, angle)
    for x in (EDGE - 5e-3, EDGE + run / 2 - 1e-3, EDGE + run + 3e-3):
        # hub heights that keep the wheel centre in the tube, at least R/10 from the wall (a wheel
        # crushed to its hub is another test's business)
        ys = [y for y in np.arange(-height, 8e-3, fine)
              if y - R < wall_height(x, points) and distance_to_wall(x, y - R, points) > 0.1 * R]
        assert len(ys) > 1000
        forces = np.array([force_vector(wall.evaluate(x, y)) for y in ys])
        jump_fine = np.max(np.linalg.norm(np.diff(forces, axis=0), axis=1))
        jump_coarse = np.max(np.linalg.norm(np.diff(forces[::10], axis=0), axis=1))
        assert jump_fine < 0.2 * jump_coarse, (x, jump_fine, jump_coarse)


@settings(max_examples=150, deadline=None)
@given(angle=st.floats(5 * DEG, 90 * DEG), height=st.floats(1e-3, 0.02), before=st.floats(0.0, 0.03),
       depth=st.floats(0.2e-3, 6e-3))
def test_approaching_a_step_tilts_the_force_backwards(angle, height, before, depth):
    """On the upper level with the centre still before the edge (cx < edge), every ray that can reach
    the face or the lower stretch points forward (psi > 0). So: with neither in reach of the
    undeformed wheel the force is the flat wall's (beta = 0, step_fraction = 0); with either in reach
    the reaction leans forward-outward (sin_beta > 0: the wall pushes the wheel back and in, see
    `ContactForce`) and part of the force is off the flat stretch (step_fraction > 0)."""
    x = EDGE - before
    points = wall_polyline((EDGE,), height, angle)
    cx, cy = x, depth - R
    step_part = points[1:4]  # the face and the lower stretch
    reach = distance_to_wall(cx, cy, step_part)
    assume(abs(reach - R) > 1e-7)
    c = stepped(height, angle).evaluate(x, depth)
    if reach > R:
        assert (c.sin_beta, c.step_fraction) == (0.0, 0.0)
    else:
        assert c.sin_beta > 0.0 and c.step_fraction > 0.0
        # the wheel is pushed backwards: the axial component of the wall's push on it is negative
        assert -c.normal_force * c.sin_beta < 0.0


def test_sharp_step_gives_finite_bounded_forces():
    """A 90 degree step, over positions from far before to far past it and depths up to a wheel
    crushed past its centre: the force stays finite and below k_r R 2 pi (every ray compressed by at
    most R over the whole circle)."""
    for height in (0.004, 0.02):
        wall = stepped(height, 90 * DEG)
        for x in np.linspace(EDGE - R - 2e-3, EDGE + R + 2e-3, 121):
            for y in np.linspace(-height, 0.03, 41):
                c = wall.evaluate(x, y)
                values = (c.normal_force, c.sin_beta, c.cos_beta, c.penetration, c.step_fraction)
                assert all(math.isfinite(v) for v in values), (x, y, c)
                assert 0.0 <= c.normal_force <= K_R * R * 2 * math.pi
                assert c.sin_beta ** 2 + c.cos_beta ** 2 == pytest.approx(1.0)
                assert 0.0 <= c.step_fraction <= 1.0


@settings(max_examples=60, deadline=None)
@given(angle=st.floats(1.5 * DEG, 90 * DEG), depth=st.floats(1e-5, 5e-3))
def test_contact_on_a_face_alone_is_the_flat_law_turned(angle, depth):
    """A 0.1 m tall face, the wheel pressing its middle at a depth d, far from both stretches: the
    radial-spring bed does not know which way the wall faces, so the force is the flat wall's at the
    same depth, along the face normal (sin a, cos a); all of it is off a flat stretch."""
    height = 0.1
    run = height / math.tan(angle)
    mid_x, mid_y = EDGE + run / 2, -height / 2
    nx, ny = math.sin(angle), math.cos(angle)
    cx, cy = mid_x - (R - depth) * nx, mid_y - (R - depth) * ny
    c = stepped(height, angle).evaluate(cx, cy + R)
    expected = FlatWallContact(R, E_STAR).evaluate(0.0, depth)
    assert c.normal_force == pytest.approx(expected.normal_force, rel=1e-9)
    assert c.sin_beta == pytest.approx(nx, abs=1e-9) and c.cos_beta == pytest.approx(ny, abs=1e-9)
    assert c.penetration == pytest.approx(depth, rel=1e-7)
    assert c.step_fraction == pytest.approx(1.0)


@settings(max_examples=100, deadline=None)
@given(angle=st.floats(5 * DEG, 90 * DEG), height=st.floats(1e-3, 0.01),
       along=st.floats(-R, R + 0.01), y=st.floats(-0.01, 0.008))
def test_penetration_is_the_geometric_overlap(angle, height, along, y):
    """The displacement sensor's embedment is the largest compression, R minus the distance from
    the centre to the nearest wall point (flat stretch, face or either corner)."""
    x = EDGE + along
    points = wall_polyline((EDGE,), height, angle)
    cx, cy = x, y - R
    expected = max(R - distance_to_wall(cx, cy, points), 0.0)
    assert stepped(height, angle).evaluate(x, y).penetration == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_penetration_at_the_convex_edge_by_hand():
    # 45 degree face, 4 mm: the lower corner is at (edge + 4 mm, -4 mm). A centre 20 mm from it along
    # the bisector of the two normals (0 and 45 degrees, i.e. 22.5 degrees) has the corner nearest:
    # the overlap is R - 20 mm = 5 mm, carried by the corner.
    corner_x, corner_y = EDGE + 0.004, -0.004
    b = 22.5 * DEG
    cx, cy = corner_x - 0.020 * math.sin(b), corner_y - 0.020 * math.cos(b)
    c = stepped(0.004, 45 * DEG).evaluate(cx, cy + R)
    assert c.penetration == pytest.approx(0.005, rel=1e-12)
    # the face and the lower stretch both bear: the reaction leans forward, less than the face normal
    assert 0.0 < math.atan2(c.sin_beta, c.cos_beta) < 45 * DEG
    assert 0.0 < c.step_fraction < 1.0


def _occluded(x, y, height, angle):
    """True where a ray could meet the wall twice within R: the centre past the face's line while
    the undeformed wheel reaches above the upper stretch's level (behind the convex edge)."""
    cx, cy = x, y - R
    h_face = (EDGE - cx) * math.sin(angle) + (0.0 - cy) * math.cos(angle)
    return h_face < 0.0 and y > 0.0


@pytest.mark.parametrize('angle_deg,height,fillet',
                         [(60, 0.004, 0.004), (30, 0.002, 0.01), (90, 0.004, 0.002), (90, 0.002, 0.02)])
def test_a_rounded_foot_is_a_tangent_arc_inside_the_face(angle_deg, height, fillet):
    """The rounded foot: a chain of chords from a point on the face to a point on the next stretch,
    each chord's normal turned a little further from the face's towards the axis', its corners on a
    circle of the radius (or of the largest radius the face holds, when the face is too short)."""
    angle = angle_deg * DEG
    sharp = stepped(height, angle).segments
    rounded = SteppedWallContact(R, E_STAR, (EDGE,), height, angle, fillet).segments
    for a, b in zip(rounded, rounded[1:]):
        assert (a.xb, a.yb) == pytest.approx((b.xa, b.ya), abs=1e-15)
    arc = [s for s in rounded if not s.is_flat][1:]
    tangent = min(fillet * math.tan(angle / 2), height / math.sin(angle))
    radius = tangent / math.tan(angle / 2)
    foot = (EDGE + height / math.tan(angle), -height)
    centre = (foot[0] + tangent, foot[1] + radius)
    assert (arc[-1].xb, arc[-1].yb) == pytest.approx((foot[0] + tangent, foot[1]), abs=1e-15)
    for s in arc:
        assert math.hypot(s.xa - centre[0], s.ya - centre[1]) == pytest.approx(radius, rel=1e-9)
    turns = [math.atan2(s.nx, s.ny) for s in [rounded[1]] + arc + [rounded[-1]]]
    assert all(later < earlier for earlier, later in zip(turns, turns[1:]))
    assert turns[0] == pytest.approx(angle) and turns[-1] == 0.0
    if tangent < height / math.sin(angle):
        assert rounded[1].xa == EDGE and rounded[1].ya == 0.0 and len(rounded) == len(sharp) + len(arc)
    assert SteppedWallContact(R, E_STAR, (EDGE,), height, angle, 0.0).segments == sharp


def test_a_rounded_foot_compresses_the_rubber_less_and_keeps_the_force_continuous():
    """What the fillet is for: carried over the step at one preload (the hub height solved for 40 N
    at each position), the deepest compression is smaller than over the sharp foot; and the force has
    no jump along the step at any hub height."""
    from scipy.optimize import brentq

    angle, height = 60 * DEG, 0.004
    sharp, rounded = stepped(height, angle), SteppedWallContact(R, E_STAR, (EDGE,), height, angle, 0.006)
    xs = np.arange(EDGE - 2e-3, EDGE + 0.012, 1e-4)

    def deepest(wall):
        def hub_at_40_newtons(x):
            return brentq(lambda y: wall.evaluate(x, y).normal_force - 40.0, -height, 0.01, xtol=1e-12)
        return max(wall.evaluate(x, hub_at_40_newtons(x)).penetration for x in xs)

    assert deepest(rounded) < 0.95 * deepest(sharp)
    for y in (1e-3, 3.5e-3 - height / 2):
        forces = np.array([force_vector(rounded.evaluate(x, y)) for x in np.arange(EDGE - R, EDGE + R, 5e-6)])
        jump_fine = np.max(np.linalg.norm(np.diff(forces, axis=0), axis=1))
        jump_coarse = np.max(np.linalg.norm(np.diff(forces[::10], axis=0), axis=1))
        assert jump_fine < 0.2 * jump_coarse


@settings(max_examples=40, deadline=None)
@given(angle=st.floats(5 * DEG, 90 * DEG), height=st.floats(1e-3, 0.01), along=st.floats(-R, R + 0.012),
       depth=st.floats(0.3e-3, 6e-3))
def test_closed_form_segment_integrals_match_ray_quadrature(angle, height, along, depth):
    """The closed forms of int delta cos(phi) and int delta sin(phi) over each segment's window,
    summed over the segments in reach, against quad over the ray angle of delta(psi) (sin, cos) with
    rho from ray casting. Positions near a step, the hub `depth` above the wall under the centre,
    so the wheel bears on the face, on either corner or on both stretches. (Positions where a ray
    could meet the wall twice are left to the next test.)"""
    x = EDGE + along
    y = depth + wall_height(x, wall_polyline((EDGE,), height, angle))
    assume(not _occluded(x, y, height, angle))
    c = stepped(height, angle).evaluate(x, y)
    fx, fy = ray_cast_force(x, y, (EDGE,), height, angle)
    scale = math.hypot(fx, fy)
    assert scale > 0.0
    assert force_vector(c) == pytest.approx(np.array([fx, fy]), rel=1e-7, abs=1e-7 * scale)


def test_each_ray_is_compressed_once_past_a_sharp_low_step():
    """BUG (contact.py, SteppedWallContact.evaluate / _segment_force): each segment's window is
    clipped only to its own end points, so once the centre is past a steep face and the wheel's
    embedment exceeds the step height, the rays just behind the convex edge are counted twice: once
    on the lower stretch they really hit and again on the upper stretch behind it (through the
    wall). Case: 2 mm sharp step, centre 5 mm past it, 3.5 mm into the lower wall - the prototype's
    embedment on a step a little lower than its 4 mm."""
    height, angle = 0.002, 90 * DEG
    x, y = EDGE + 0.005, 0.0035 - height
    c = stepped(height, angle).evaluate(x, y)
    fx, fy = ray_cast_force(x, y, (EDGE,), height, angle)
    got = force_vector(c)
    assert got == pytest.approx(np.array([fx, fy]), rel=1e-6), (
        f'closed form {got} N, first-hit ray quadrature ({fx:.6g}, {fy:.6g}) N')


# --- equations of motion ------------------------------------------------------------------------------------

def test_initial_state_is_an_exact_static_equilibrium():
    """At rest on both stops with zero thrust: every force balances to round-off, so the state does
    not move. Round-off of the ~1 N terms is ~1e-16 N; 1e-9 N leaves room for any sane form.
    BUG (plant.py, PlantModel.initial_state): y is set so that the stop carries return_preload, but
    the return spring pulls with return_preload + return_stiffness (y - hub_retracted), which is
    smaller there; the hub is left with return_stiffness * return_preload / stop_stiffness = 2e-4 N
    (u' = 2e-3 m/s^2). Exact: y = hub_retracted - return_preload / (stop_stiffness + return_stiffness)."""
    residuals = []
    for scene in ('prototype', 'orbit', 'continuous', 'stiff'):
        params = load_scene(scene).plant
        model = PlantModel(params)
        state = model.initial_state()
        rate = model.rhs(0.0, state, 0.0)
        for index in (X, Y, 2, OMEGA, THRUST, Q, 8):
            assert rate[index] == 0.0, (scene, STATE_NAMES[index])
        assert abs(rate[V] * params.carriage_mass) <= 1e-9, scene
        radial = rate[U] * params.hub_mass
        if abs(radial) > 1e-9:
            residuals.append(f'{scene}: {radial:.3g} N')
    assert not residuals, f'unbalanced radial force on the hub at the initial state: {", ".join(residuals)}'


# --- the ROS2 integrator ----------------------------------------------------------------------------------------

def _ros2_solve(fun, y0, t0, t1, n, scales, jacobian_interval=1):
    integrator = Ros2(scales, jacobian_interval)
    y, h = np.array(y0, dtype=float), (t1 - t0) / n
    for k in range(n):
        y = integrator.step(fun, t0 + k * h, y, h)
    # the step guard must not have split any step: the order is that of the fixed-step method
    assert getattr(integrator, 'splits', 0) == 0
    return y, integrator


def test_ros2_is_second_order_on_a_linear_problem():
    a = np.array([[-1.0, 2.0], [-2.0, -1.0]])
    exact = expm(a) @ np.array([1.0, 0.0])
    errors = [np.linalg.norm(_ros2_solve(lambda t, y: a @ y, [1.0, 0.0], 0.0, 1.0, n, [1.0, 1.0])[0] - exact)
              for n in (50, 100, 200, 400)]
    ratios = [errors[i] / errors[i + 1] for i in range(3)]
    assert all(r == pytest.approx(4.0, rel=0.1) for r in ratios), ratios


def test_ros2_keeps_second_order_with_a_frozen_jacobian():
    """A W-method keeps its order for any matrix in place of the Jacobian: here the Jacobian of the
    first step is kept for the whole nonlinear, non-autonomous run."""
    def fun(t, y):
        return np.array([-y[0] ** 2 + math.sin(t)])
    reference = solve_ivp(fun, (0.0, 2.0), [1.0], method='DOP853', rtol=1e-13, atol=1e-14).y[0, -1]
    errors = []
    for n in (40, 80, 160, 320):
        y, integrator = _ros2_solve(fun, [1.0], 0.0, 2.0, n, [1.0], jacobian_interval=10 ** 9)
        assert integrator.jacobians == 1
        errors.append(abs(y[0] - reference))
    ratios = [errors[i] / errors[i + 1] for i in range(3)]
    assert all(r == pytest.approx(4.0, rel=0.15) for r in ratios), ratios


def test_ros2_damps_very_stiff_modes():
    """L-stability: y' = lambda y with h lambda = -1e6 is damped at once (the stability function of
    ROS2 tends to 0 at infinity, since gamma^2 - 2 gamma + 1/2 = 0), never amplified."""
    integrator = Ros2([1.0], 1)
    y = np.array([1.0])
    for _ in range(5):
        y = integrator.step(lambda t, s: -1e6 * s, 0.0, y, 1.0)
        assert np.all(np.isfinite(y)) and abs(y[0]) <= 1e-5
    # and a moderately stiff mode with exact decay exp(-1000) is not made to oscillate or grow
    y = integrator.step(lambda t, s: -1e3 * s, 0.0, np.array([1.0]), 1.0)
    assert abs(y[0]) < 1e-2


def _prototype_state_at(t_end, overrides=()):
    scene = load_scene('prototype', ['rate=500', 'sensors.noise=false', *overrides])
    run = scene.run
    sim = PlantSimulator(scene.plant, scene.sensors, period=run.period)
    while sim.time < t_end - 1e-9:
        sim.step(run.open_loop_thrust(sim.time))
    assert sim.failure is None
    return sim


def test_ros2_is_second_order_on_the_plant():
    """From a rolling state of the prototype (t = 2 s, on the first flat stretch, the drive at its
    set point), a thrust command step from 85 to 100 N excites the actuator and the radial modes;
    20 ms against a tight Radau solution, with h halved three times."""
    sim = _prototype_state_at(2.0)
    assert sim.observation().regime is Regime.STEADY_ROLLING
    model, s0, t0 = sim.model, sim.state.copy(), sim.time

    def fun(t, s):
        return model.rhs(t, s, 100.0)
    scales = np.array(STATE_SCALES)
    reference = solve_ivp(fun, (t0, t0 + 0.02), s0, method='Radau', rtol=1e-12, atol=scales * 1e-13)
    assert reference.success
    errors = []
    for n in (50, 100, 200):
        y, _ = _ros2_solve(fun, s0, t0, t0 + 0.02, n, STATE_SCALES)
        errors.append(np.max(np.abs(y - reference.y[:, -1]) / scales))
    ratios = [errors[i] / errors[i + 1] for i in range(2)]
    assert all(r == pytest.approx(4.0, rel=0.1) for r in ratios), (errors, ratios)


# --- terms a scene does not need -------------------------------------------------------------------------------

def _forbid(*_args, **_kwargs):
    raise AssertionError('called a term the scene does not need')


def _open_loop_run(scene):
    """Step the plant through the scene's open-loop thrust, reading its sensors every tick."""
    run = scene.run
    sim = PlantSimulator(scene.plant, scene.sensors, period=run.period)
    for _ in range(int(round(run.duration * run.rate))):
        sim.step(run.open_loop_thrust(sim.time))
        sim.sensors()
    assert sim.failure is None
    return sim


def test_continuous_tube_never_evaluates_the_step_contact(monkeypatch):
    scene = load_scene('continuous', ['duration=2.5', 'rate=200'])
    assert isinstance(PlantModel(scene.plant).contact, FlatWallContact)
    monkeypatch.setattr(SteppedWallContact, 'evaluate', _forbid)
    sim = _open_loop_run(scene)
    assert sim.observation().normal_force > 10.0  # it did bear on the wall
    # control: the stepped tube does evaluate it, so the patch is effective
    with pytest.raises(AssertionError, match='does not need'):
        _open_loop_run(load_scene('prototype', ['duration=0.05', 'rate=200']))
    # and a step of zero height is a continuous tube too
    assert isinstance(PlantModel(load_scene('prototype', ['step_height=0']).plant).contact, FlatWallContact)


def _resistance(model):
    """The axial load on the wheel at the stowed position (a number, or a function of x)."""
    return model.resistance(0.0) if callable(model.resistance) else model.resistance


def test_orbit_has_no_gravity_term():
    orbit = load_scene('orbit').plant
    model = PlantModel(orbit)
    assert orbit.gravity == 0.0 and model.has_gravity is False
    assert _resistance(model) == pytest.approx(orbit.load * orbit.load_share, rel=1e-15)  # 100 N / 6
    ground = load_scene('prototype').plant
    ground_model = PlantModel(ground)
    assert ground_model.has_gravity is True
    assert _resistance(ground_model) == pytest.approx(ground.load * ground.load_share
                                                      + ground.carriage_mass * ground.gravity, rel=1e-15)


def test_no_noise_generator_where_noise_is_off(monkeypatch):
    calls = []
    real = np.random.default_rng

    def counting(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)
    monkeypatch.setattr(np.random, 'default_rng', counting)
    assert sensors_module.np.random.default_rng is counting
    # noise on: one seeded generator (control that the patch sees the sensor model's calls)
    SensorModel(SensorParams(noise=True, seed=7))
    assert calls == [(7,)]
    calls.clear()
    monkeypatch.setattr(np.random, 'default_rng', _forbid)
    off = SensorModel(SensorParams(noise=False))
    assert off.generator is None
    silent = SensorModel(SensorParams(noise=True, **{f'{c}_noise': 0.0 for c in sensors_module.CHANNELS}))
    assert silent.generator is None
    sim = _open_loop_run(load_scene('prototype', ['sensors.noise=false', 'duration=0.5', 'rate=200']))
    sample, truth = sim.sensors(), sim.observation()
    # exact readings, only rounded to the resolution (the load cell's noise alone would be 0.2 N)
    assert truth.preload > 10.0
    assert sample.preload == round(truth.preload / 0.01) * 0.01
    assert sample.embedment == round(truth.embedment / 1e-6) * 1e-6


# --- energy ---------------------------------------------------------------------------------------------

def _hub_state(y, u, x=0.01):
    state = [0.0] * N_STATES
    state[X], state[Y], state[U] = x, y, u
    return state


@settings(max_examples=15, deadline=None)
@given(depth=st.floats(0.5e-3, 6e-3), period=st.floats(0.05, 5.0), second=st.floats(-0.4, 0.4),
       start=st.floats(-0.2e-3, 0.5e-3))
def test_normal_contact_does_no_net_work_over_a_closed_cycle(depth, period, second, start):
    """Prescribed hub motion y(t) = start + depth sin^2(pi t/T) + second depth sin^2(2 pi t/T)
    (in, out, back to where it began) against a flat wall. The contact's force on the hub is
    -F_n with F_n = max(F_el(y) + tau_c K u, 0) (plant docstring), so its work over the cycle is
    W = -int F_n u dt = -int F_el dy - int (F_n - F_el) u dt. The elastic part is a function of y
    alone, so it integrates to zero over a closed cycle; the rest is never positive: unclamped
    (F_n - F_el) u = tau_c K u^2 >= 0, clamped to zero while unloading (u < 0) it is -F_el u >= 0.
    So W <= 0, and W equals minus that dissipation, computed here from the documented law."""
    params = load_scene('continuous').plant
    model = PlantModel(params)
    flat = FlatWallContact(params.wheel_radius, params.contact_modulus)
    hertz_k = 4.0 / 3.0 * params.contact_modulus * math.sqrt(params.wheel_radius)
    t = np.linspace(0.0, period, 4001)
    w1, w2 = math.pi / period, 2.0 * math.pi / period
    y = start + depth * np.sin(w1 * t) ** 2 + second * depth * np.sin(w2 * t) ** 2
    u = depth * w1 * np.sin(2 * w1 * t) + second * depth * w2 * np.sin(2 * w2 * t)
    on_hub = np.empty_like(t)
    elastic = np.empty_like(t)
    for i in range(t.size):
        observation = model.observe(float(t[i]), _hub_state(float(y[i]), float(u[i])))
        on_hub[i] = -observation.preload  # the radial force of the contact on the hub
        elastic[i] = flat.evaluate(0.0, float(y[i])).normal_force
    work = np.trapezoid(on_hub * u, t)
    stiffness = 1.5 * hertz_k ** (2.0 / 3.0) * elastic ** (1.0 / 3.0)
    damped = np.where(elastic > 0.0, np.maximum(elastic + params.contact_damping_time * stiffness * u, 0.0), 0.0)
    dissipation = np.trapezoid((damped - elastic) * u, t)
    energy_scale = np.trapezoid(np.abs(elastic * u), t)
    assert work <= 1e-6 * energy_scale
    assert work == pytest.approx(-dissipation, rel=1e-6, abs=1e-6 * energy_scale)
    assert dissipation > 0.0


def test_traction_extracts_energy_over_a_run():
    """Tangential contact over the whole prototype run, from rest. The power the traction T takes
    from the mechanics is T v_slip: the motor drives the wheel surface at omega R against T, and T
    drives the carriage at v_t, so W = int T v_slip dt > 0 means friction extracted energy.
    With the relaxation state q (q(0) = 0) and the elastic traction T_e(q) = L (1 - (1 - |q|/q_sat)^3)
    sign q (L = mu F_N), the stored energy is E_s = L q_sat (u - (1 - (1 - u)^4)/4), u = |q|/q_sat,
    and dq/dt = v_slip - r(q) with r(q) q >= 0 (relaxation while rolling, saturation while sliding).
    So T_e v_slip = dE_s/dt + T_e r >= dE_s/dt and, integrated, W >= E_s(end) - E_s(0) = E_s(end)
    (up to the rubber's damping on dq/dt and the drift of L and q_sat with the normal force, both
    small here): a fortiori W >= -E_s(end). The integral is sampled at the control ticks (trapezoid)."""
    scene = load_scene('prototype', ['rate=200', 'sensors.noise=false'])
    run = scene.run
    sim = PlantSimulator(scene.plant, scene.sensors, period=run.period)
    times, power = [0.0], [0.0]
    for _ in range(int(round(run.duration * run.rate))):
        sim.step(run.open_loop_thrust(sim.time))
        o = sim.observation()
        times.append(sim.time)
        power.append(o.traction * o.slip_speed)
    assert sim.failure is None and sim.deployed
    power = np.array(power)
    work = np.trapezoid(power, times)
    o = sim.observation()
    q_sat = scene.plant.relaxation_length * o.creep_saturation
    used = min(abs(sim.state[Q]) / q_sat, 1.0)
    stored = o.mu * o.normal_force * q_sat * (used - (1.0 - (1.0 - used) ** 4) / 4.0)
    assert stored >= 0.0
    assert work >= -stored
    assert work >= stored - 1e-3 * np.trapezoid(np.abs(power), times)
    assert work > 0.0
