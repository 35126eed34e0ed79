"""The preload controller node's policy, pure (no rclpy): which regime answers a sample, what is sent.

`regime_reading` reads a regime message's statuses; `SamplePairing` says which regime stamp a
sample is answered with (its own or the previous sample's) and keeps the samples that wait for
theirs (``regime_wait``); `ControllerLoop` answers a sample with a command (held, never NaN, when
the pure controller raises) and keeps the counts and values of /diagnostics; `EstimateGate` says
when the estimate goes out. Stamps are integer nanoseconds, times of the steady clock too; sample
and node times are seconds. The node's contract: docs/design.md, "The preload controller".
"""
from __future__ import annotations

import math
from collections import OrderedDict
from typing import Iterable, Sequence

from tdrive_control.controller import Command, ControlInput, ControlStatus, PreloadController
from tdrive_control.health import WARN, CommandHealth
from tdrive_control.interfaces import REGIME_STATUS, REGIME_TOPIC, THRUST_TOPIC
from tdrive_control.key_values import fmt
from tdrive_control.model.regimes import Regime
from tdrive_control.regime_buffer import DEFAULT_REGIME, RegimeBuffer

CONTROLLER_NEEDS = (('axial', 'position'), ('axial', 'velocity'), ('arm', 'position'), ('embedment', 'position'),
                    ('preload', 'effort'), ('wheel', 'velocity'))
"""The (joint, field) pairs of a `ControlInput`, in its field order after stamp and regime."""
PENDING_LOOKS = 4
"""Looks per regime_wait for samples that waited that long for their regime (each a wake-up of the
executor): a sample waits between regime_wait and 1.25 regime_wait before the fallback."""
ESTIMATE_PERIOD = 0.1
"""Sample-time seconds between estimate messages at most; one goes out at once when the belief changes."""
CLOCK_MISMATCH_S = 1e6
"""A stale sample this far from the node's clock (about 12 days) means use_sim_time is not set."""


def regime_reading(statuses: Iterable) -> tuple[Regime, float] | None:
    """The regime and the identified E* (Pa; NaN when absent or unreadable) of a regime message.

    Parameters
    ----------
    statuses
        The message's DiagnosticStatus objects (name, message, values of key and value).

    Returns
    -------
    tuple or None
        (regime, E*), or None when no ``tdrive/regime`` status names a regime.

    """
    status = next((s for s in statuses if s.name == REGIME_STATUS), None)
    try:
        regime = Regime(status.message)
    except (AttributeError, ValueError):
        return None
    for item in status.values:
        if item.key == 'device_modulus':
            try:
                return regime, float(item.value)
            except ValueError:
                break
    return regime, math.nan


class SamplePairing:
    """Which regime stamp answers each sample, and the samples that wait for theirs.

    Parameters
    ----------
    pairing
        own (the regime of the sample's own stamp) or previous (that of the sample before it).
    wait
        Wall seconds a sample may wait for its regime; 0: none waits.

    """

    def __init__(self, pairing: str = 'own', wait: float = 0.0) -> None:
        self.pairing, self.wait = pairing, wait
        self._previous: int | None = None
        self._pending: OrderedDict[int, tuple[object, int]] = OrderedDict()
        """Samples by the stamp of the regime they wait for, with their arrival (steady ns)."""

    def look_period(self) -> float | None:
        """Wall seconds between looks for samples that waited too long; None while none may wait."""
        return self.wait / PENDING_LOOKS if self.wait > 0.0 else None

    def offer(self, sample: object, key: int, regimes: RegimeBuffer, now_ns: int) -> tuple[object, int | None] | None:
        """The sample stamped `key` and the regime stamp to answer it with now (None: the default
        regime, for the first sample paired with the previous), or None when it waits for its regime."""
        if self.pairing == 'previous':
            wanted, self._previous = self._previous, key
            if wanted is None:  # the first sample has no previous one: the default regime, deterministically
                return sample, None
        else:
            wanted = key
        if self.wait > 0.0 and wanted not in regimes:
            self._pending[wanted] = (sample, now_ns)  # answered when its regime comes
            return None
        return sample, wanted

    def arrived(self, key: int) -> object | None:
        """The sample that waited for the regime stamped `key`, if one did (it waits no more)."""
        waiting = self._pending.pop(key, None)
        return None if waiting is None else waiting[0]

    def overdue(self, now_ns: int) -> list[tuple[object, int]]:
        """The samples that waited longer than `wait` (every one once `wait` is 0), oldest first,
        each with the regime stamp it waited for: they are answered with the latest regime."""
        limit = now_ns - int(self.wait * 1e9)
        due = []
        while self._pending:
            key, (sample, arrived) = next(iter(self._pending.items()))
            if arrived > limit and self.wait > 0.0:
                break
            del self._pending[key]
            due.append((sample, key))
        return due


class EstimateGate:
    """When the controller's estimate goes out: at once when the ratios, their sources or the E* in
    use change, and every `period` of sample time otherwise."""

    def __init__(self, period: float = ESTIMATE_PERIOD) -> None:
        self.period = period
        self._sent: tuple | None = None
        self._sent_at = -math.inf

    def values(self, command: Command) -> tuple[str, ...] | None:
        """What the estimate status says (`ESTIMATE_KEYS`) for `command`, if one is due; else None."""
        estimate = command.estimate
        if estimate is None:
            return None
        belief = (estimate.friction_ratio, estimate.friction_source, estimate.demand_ratio, estimate.demand_source,
                  command.contact_modulus, estimate.grip_limits)
        if belief == self._sent and command.stamp - self._sent_at < self.period:
            return None
        self._sent, self._sent_at = belief, command.stamp
        return (fmt(estimate.friction_ratio), estimate.friction_source.value, fmt(estimate.demand_ratio),
                estimate.demand_source.value, fmt(command.contact_modulus), fmt(estimate.traction),
                fmt(estimate.utilisation), fmt(estimate.age), str(estimate.grip_limits))


class ControllerLoop:
    """The answer to each sensor sample, and what /diagnostics says of the answers.

    Parameters
    ----------
    controller
        The pure controller; its parameters are read live (a run-time change applies at once).

    """

    def __init__(self, controller: PreloadController) -> None:
        self.controller = controller
        self.regimes = RegimeBuffer()
        self.health = CommandHealth()
        self.commands = self.errors = self.nonfinite = self.bad_regimes = 0
        self.last_command: Command | None = None
        self.thrust = 0.0
        """The thrust sent last (N): the last command's, or the one before it when that was not finite."""
        self.regime_used = DEFAULT_REGIME

    def answer(self, t: float, regime_key: int | None, values: Sequence[float], problem: str | None, now: float
               ) -> tuple[Command, str | None, bool]:
        """The command answering one sample; `thrust` is then what to send.

        Parameters
        ----------
        t
            The sample's stamp (s).
        regime_key
            The stamp (ns) of the regime to answer it with; None: the default regime.
        values
            The sample's `CONTROLLER_NEEDS`, NaN where unreadable.
        problem
            What was wrong with the sample, if anything.
        now
            The node's clock (s).

        Returns
        -------
        tuple
            The command; the log line of a controller error, if the controller raised; and whether
            the command may change a status level.

        """
        regime = self.regimes.regime_for(regime_key)
        self.regime_used = regime
        controller, error = self.controller, None
        try:
            payload = self.regimes.payload
            command = controller.update(ControlInput(t, regime, *values, math.nan if payload is None else payload),
                                        now=now)
        except Exception as exc:  # noqa: BLE001 - the pure code raised: hold, never crash the loop
            command = controller.hold(t, ControlStatus.HELD_ERROR, f'{type(exc).__name__}: {exc}')
            self.errors += 1
            self.health.window['errors'] += 1
            error = f'controller failed on the sample at {t:.6f} s: {exc}; thrust held'
        if math.isfinite(command.thrust):
            self.thrust = command.thrust
        else:  # never, by the controller's contract; never sent either: the thrust before it goes out
            self.nonfinite += 1
            self.health.window['errors'] += 1
        self.commands += 1
        self.last_command = command
        p = controller.params
        notable = self.health.count(command, problem, saturated=command.thrust >= p.thrust_max,
                                    old_regime=self.regimes.age > p.stale_timeout)
        return command, error, notable

    def command_level(self, ros_time: float) -> tuple[int, str]:
        """(level, message) of the thrust-command status, at the node's clock `ros_time` (s)."""
        command = self.last_command
        mismatch = command is not None and command.status is ControlStatus.HELD_STALE and \
            abs(ros_time - command.stamp) > CLOCK_MISMATCH_S
        return self.health.level(command, thrust_max=self.controller.params.thrust_max,
                                 regimes_received=self.regimes.received, default_regime=DEFAULT_REGIME.value,
                                 clock_mismatch=mismatch)

    def input_report(self) -> tuple[tuple[int, str] | None, list[tuple[str, str]]]:
        """The controller's part of the sensor-input status: its problem (level, message) if any, and values."""
        health, regimes = self.health, self.regimes
        problem = None
        if health.window['bad']:
            problem = (WARN, f'{health.window["bad"]} bad sample(s) (last: {health.last_problem})')
        return problem, [
            ('bad_samples', str(health.bad_samples)),
            ('last_problem', health.last_problem),
            ('regimes_received', str(regimes.received)),
            (f'received:{REGIME_TOPIC}', str(regimes.received + self.bad_regimes)),  # against the detector's count
            ('bad_regimes', str(self.bad_regimes)),
        ]

    def command_values(self, ros_time: float) -> list[tuple[str, str]]:
        """The thrust-command status's values, at the node's clock `ros_time` (s)."""
        command, health, regimes, p = self.last_command, self.health, self.regimes, self.controller.params

        def value(name: str) -> str:
            return fmt(float(getattr(command, name))) if command is not None else ''

        return [
            ('status', command.text if command else ''),
            ('thrust_N', fmt(float(self.thrust))),
            ('preload_target_N', value('preload_target')),
            ('mu', value('mu')),
            ('beta_rad', value('beta')),
            ('gamma_rad', value('gamma')),
            ('demand_N', value('demand')),
            ('last_stamp_s', f'{command.stamp:.9f}' if command else ''),
            ('node_time_s', f'{ros_time:.9f}'),
            ('commands', str(self.commands)),
            (f'published:{THRUST_TOPIC}', str(self.commands)),  # the recorder's and the report's loss count
            ('held', str(health.held)),
            ('last_held', health.last_held),
            ('errors', str(self.errors + self.nonfinite)),
            ('saturated_window', str(health.window['saturated'])),
            ('model_limited_window', str(health.window['limits'])),
            ('regime', self.regime_used.value),
            ('regime_matched', str(regimes.matched)),
            ('regime_latest', str(regimes.latest)),
            ('regime_none', str(regimes.none)),
            ('regime_age_s', fmt(float(regimes.age))),
            ('thrust_max_N', fmt(float(p.thrust_max))),
            ('integral_N', fmt(float(self.controller.integral))),
        ]
