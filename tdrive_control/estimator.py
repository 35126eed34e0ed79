"""What the controller learns of the device online: the traction it carries and the friction it has.

`DeviceEstimator.update` takes one sample while the wheel rolls steadily on a wall and keeps two
bounded ratios against the model: `demand_ratio` (the traction carried over the model's demand) and
`friction_ratio` (the friction available over the model's at the same pressure). Both rest on
equations the model already has (docs/estimation.md): the preload equilibrium of eq. 48 read as an
observer of the traction, and the traction-creep law of eq. 31-32 read for the utilisation of the
contact. Until it has learned, and when its estimate is out of date, the friction is the model's
times a cautious prior (`friction_prior`) and the traction the model's. Pure Python, no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum


class EstimateSource(Enum):
    """Where a ratio the controller uses comes from."""

    MODEL = 'model'
    """No estimate yet, or one out of date: the model's value, the friction at its cautious prior."""
    ESTIMATED = 'estimated'


@dataclass(frozen=True)
class EstimatorSettings:
    """Limits and time constants of the estimate (the controller's parameters, in seconds)."""

    relaxation_length: float = 0.009
    filter_time: float = 0.5
    settle_time: float = 1.0
    update_time: float = 1.0
    lifetime: float = 60.0
    min_speed: float = 2e-3
    min_utilisation: float = 0.6
    max_loading_rate: float = 10.0
    creep_tolerance: float = 0.03
    relaxations: float = 3.0
    friction_prior: float = 1.0
    friction_ratio_min: float = 0.5
    friction_ratio_max: float = 1.3
    demand_ratio_max: float = 2.0
    saturation_filter_time: float = 0.1


@dataclass(frozen=True)
class Estimate:
    """What the controller believes of the device at one stamp."""

    stamp: float
    friction_ratio: float
    friction_source: EstimateSource
    demand_ratio: float
    demand_source: EstimateSource
    traction: float
    """Traction the equilibrium observer reads (N), NaN while none."""
    utilisation: float
    """Share of the available friction the contact uses (eq. 31-32), NaN while none."""
    age: float
    """s since the last accepted sample (inf before the first)."""
    grip_limits: int = 0
    """Times the contact was read at the end of its grip (a slip, or the creep of full sliding)."""


def creep_excess(utilisation: float) -> float:
    """C |s| / F_x of the traction-creep law at a utilisation x = F_x / (mu F_N): 1 at x = 0, 3 at 1.

    With u = |s| / s_sat, eq. 31-32 give ``x = 1 - (1 - u)^3`` and ``s_sat = 3 mu F_N / C``, so
    ``C |s| / F_x = 3 u / x``, where ``C = 32 G a^2 / (4 - 3 nu)`` is eq. 33's creep stiffness.
    """
    x = min(max(utilisation, 0.0), 1.0)
    if x < 1e-9:
        return 1.0
    u = 1.0 - (1.0 - x) ** (1.0 / 3.0)
    return 3.0 * u / x


def utilisation_from_excess(excess: float) -> float:
    """The inverse of `creep_excess` on [1, 3] (bisection to 1e-9: the function is monotonic)."""
    if excess <= 1.0:
        return 0.0
    if excess >= 3.0:
        return 1.0
    low, high = 0.0, 1.0
    while high - low > 1e-9:
        middle = 0.5 * (low + high)
        if creep_excess(middle) < excess:
            low = middle
        else:
            high = middle
    return 0.5 * (low + high)


class DeviceEstimator:
    """Bounded online ratios of the device against the model (module docstring)."""

    def __init__(self, settings: EstimatorSettings | None = None):
        self.settings = settings or EstimatorSettings()
        self.reset()

    def reset(self) -> None:
        self._filtered: dict[str, float] = {}
        self._steady_since: float | None = None
        self._last_stamp: float | None = None
        self._accepted_at: float | None = None
        self._friction = self.settings.friction_prior
        self._demand = 1.0
        self._deflection = 0.0
        self._traction = math.nan
        self._utilisation = math.nan
        self.refused = 0
        self.grip_limits = 0
        self._saturated = False

    def _filter(self, name: str, value: float, dt: float, tau: float | None = None) -> float:
        previous = self._filtered.get(name)
        tau = self.settings.filter_time if tau is None else tau
        value = value if previous is None else previous + (value - previous) * (1.0 - math.exp(-dt / tau))
        self._filtered[name] = value
        return value

    def update(self, stamp: float, steady: bool, rolling_speed: float, slip_speed: float, normal_force: float,
               traction: float, creep_stiffness: float, model_mu: float, model_demand: float) -> None:
        """One sample.

        Parameters
        ----------
        stamp : float
            Sample time (s).
        steady : bool
            The wheel rolls steadily on one wall (the detector's steady rolling, no step).
        rolling_speed, slip_speed : float
            ``(|Omega R| + |v|) / 2`` and ``Omega R - v`` (m/s).
        normal_force : float
            The measured radial preload (N).
        traction : float
            The traction the equilibrium observer reads (N).
        creep_stiffness : float
            Eq. 33's C = 32 G a^2 / (4 - 3 nu) of the device's contact at this preload (N).
        model_mu : float
            The model's combined coefficient at this preload, on the device's contact.
        model_demand : float
            The traction the model expects the wheel to carry (N).

        """
        s = self.settings
        dt = 0.0 if self._last_stamp is None else max(stamp - self._last_stamp, 0.0)
        self._last_stamp = stamp
        values = (rolling_speed, slip_speed, normal_force, traction, creep_stiffness, model_mu, model_demand)
        if not all(math.isfinite(v) for v in values):
            self.refused += 1
            return
        # the contact's deflection, as the plant's relaxation-length law builds it (the creep is q / sigma),
        # saturating at the deflection of full sliding under the model's friction
        sigma = s.relaxation_length
        q = self._deflection
        q_sat = sigma * 3.0 * model_mu * normal_force / creep_stiffness if creep_stiffness > 0.0 else math.inf
        used = min(abs(q) / q_sat, 1.0) if q_sat > 0.0 else 1.0
        q += dt * (slip_speed - rolling_speed * q / sigma - abs(slip_speed) * q * used ** 4 / max(q_sat, 1e-12))
        self._deflection = min(max(q, -q_sat), q_sat)
        if not steady or rolling_speed < s.min_speed:
            self._steady_since = None
            self._filtered.clear()
            self._saturated = False
            return
        if self._steady_since is None:
            self._steady_since = stamp
        creep = self._filter('creep', abs(self._deflection) / sigma, dt)
        slip_ratio = abs(self._filter('slip', slip_speed, dt)) / max(self._filter('rolling', rolling_speed, dt), 1e-9)
        force = self._filter('force', normal_force, dt)
        # the loading rate without differentiating the noise: two low-passes of the force lag a ramp by
        # their time constants, so their difference over the constants' difference is its slope
        slow = self._filter('force_slow', normal_force, dt, 2.0 * s.filter_time)
        rate = (force - slow) / s.filter_time
        carried = self._filter('traction', traction, dt)
        stiffness = self._filter('stiffness', creep_stiffness, dt)
        mu = self._filter('mu', model_mu, dt)
        demand = self._filter('demand', model_demand, dt)
        self._check_saturation(stamp, dt, rolling_speed, slip_speed, normal_force, creep_stiffness, model_mu,
                               model_demand, carried)
        # The deflection relaxes with the time constant sigma / v: after a regime change (a step above
        # all) it carries what the change left for a few of them, and the traction is not the load.
        settle = max(s.settle_time, s.relaxations * sigma / max(rolling_speed, s.min_speed))
        if stamp - self._steady_since < settle or abs(rate) > s.max_loading_rate or \
                abs(slip_ratio - creep) > s.creep_tolerance * creep:
            return
        if carried <= 0.0 or force <= 0.0 or mu <= 0.0 or demand <= 0.0:
            self.refused += 1
            return
        gain = 1.0 - math.exp(-dt / s.update_time)
        self._refresh(stamp)
        self._demand += (carried / demand - self._demand) * gain
        self._traction = carried
        self._accepted_at = stamp
        # The creep excess takes the traction as the model's demand, raised by what the observer shows
        # beyond it: the observer reads the traction to some 10 %, and near the linear law a 10 % error of
        # the traction is a 30 % error of the utilisation; the model's demand is exact where it holds.
        traction = demand * min(max(self._demand, 1.0), s.demand_ratio_max)
        self._utilisation = utilisation = utilisation_from_excess(stiffness * creep / traction)
        if utilisation >= s.min_utilisation:
            friction = traction / (utilisation * force) / mu
        else:
            # Within the creep law's nearly linear part the limit does not show, but its being below
            # min_utilisation bounds the friction from below: raise the belief to that bound, never lower it.
            friction = max(traction / (s.min_utilisation * force) / mu, self._friction)
        self._friction += (friction - self._friction) * gain

    def _check_saturation(self, stamp: float, dt: float, rolling_speed: float, slip_speed: float,
                          normal_force: float, creep_stiffness: float, model_mu: float, model_demand: float,
                          carried: float) -> None:
        """The grip's end before a slip: a creep at or beyond the law's full-sliding creep.

        By eq. 31-32 the creep of a traction F_x is at most ``3 F_x / C`` (the creep excess of a
        contact using all its friction, `creep_excess(1)`); beyond it the contact slides. While the
        preload is let go after a step or the start, a device short of the model's friction shows
        this creep for the 0.5-1 s before its carriage runs back (docs/estimation.md, "The end of
        the grip"); the slow estimate, which waits for the deflection to relax, has not read it by
        then. So once the wheel has rolled steadily for settle_time, a creep whose low-pass over
        saturation_filter_time reaches ``3 F_x / C`` bounds the friction by what the contact carries
        at this preload under the model's rolling coefficient, as a slip does (`grip_limit`): once
        per crossing. F_x is the traction best known: the higher of the traction believed (the
        model's demand, raised by what the estimate has learned) and the observer's low-passed
        reading (`carried`), as a slip reads it. Under a load heavier than the controller was told
        the believed demand alone would inflate the creep excess by the load's ratio and call a
        contact with grip to spare saturated; on an unseen draw of the envelope that raised the mean
        thrust of five slip-free cases by 5-10 N (docs/estimation.md).
        """
        s = self.settings
        fast = abs(self._filter('slip_fast', slip_speed, dt, s.saturation_filter_time))
        rolling = self._filter('rolling_fast', rolling_speed, dt, s.saturation_filter_time)
        if stamp - self._steady_since < s.settle_time:
            return
        traction = max(model_demand * min(max(self._demand, 1.0), s.demand_ratio_max), carried)
        saturated = creep_stiffness * fast / max(rolling, 1e-9) >= creep_excess(1.0) * traction
        if saturated and not self._saturated:
            self.grip_limit(stamp, traction, normal_force, model_mu)
        self._saturated = saturated

    def grip_limit(self, stamp: float, traction: float, normal_force: float, model_mu: float) -> None:
        """The contact at the end of its grip: it carried `traction` at `normal_force` and could carry
        no more (a slip, or the creep of full sliding), so the device's friction is at most
        traction / normal_force, read against `model_mu`, the model's coefficient of the way it was
        carried; the belief drops to that at once (never raised by this)."""
        if not all(math.isfinite(v) and v > 0.0 for v in (traction, normal_force, model_mu)):
            return
        self._refresh(stamp)
        self._friction = min(self._friction, traction / normal_force / model_mu)
        self._accepted_at = stamp
        self.grip_limits += 1

    def _live(self, stamp: float) -> bool:
        """A sample was accepted within the lifetime."""
        return self._accepted_at is not None and stamp - self._accepted_at <= self.settings.lifetime

    def _refresh(self, stamp: float) -> None:
        """Before learning: an estimate out of date is learned again from the prior."""
        if not self._live(stamp):
            self._friction, self._demand = self.settings.friction_prior, 1.0

    def estimate(self, stamp: float) -> Estimate:
        """The ratios to use at `stamp`: the estimate, or the model's (the prior) when it is out of date."""
        age = math.inf if self._accepted_at is None else stamp - self._accepted_at
        live = self._live(stamp)
        source = EstimateSource.ESTIMATED if live else EstimateSource.MODEL
        s = self.settings
        friction = min(max(self._friction if live else s.friction_prior, s.friction_ratio_min), s.friction_ratio_max)
        demand = min(max(self._demand, 1.0), s.demand_ratio_max) if live else 1.0
        return Estimate(stamp, friction, source, demand, source, self._traction, self._utilisation, age,
                        self.grip_limits)
