"""Health levels of the nodes' inputs, as pure functions (no rclpy): what /diagnostics reports.

A level is an int, as diagnostic_msgs numbers them: `OK` 0, `WARN` 1, `ERROR` 2; a health is a
(level, message) pair. `tdrive_control.nodes.diagnostics` turns one into a DiagnosticStatus.
"""
from __future__ import annotations

import math

OK, WARN, ERROR = 0, 1, 2


def input_health(*, stale: bool, age: float, stale_timeout: float, rate: float, problem: tuple[int, str] | None,
                 incompatible_qos: int) -> tuple[int, str]:
    """The health of a node's sensor input.

    Parameters
    ----------
    stale
        No sample for longer than `stale_timeout` (wall clock).
    age
        Wall seconds since the last sample; NaN before the first.
    stale_timeout
        s, for the message.
    rate
        Samples per wall second in the reporting window.
    problem
        (level, message) of the node's own trouble with the samples, if any.
    incompatible_qos
        Peers whose QoS cannot match.

    Returns
    -------
    tuple
        (level, message).

    """
    if stale:
        level, message = ERROR, (f'stale: no sensor sample for {age:.3f} s '
                                 f'(stale_timeout {stale_timeout:g} s, wall clock)')
    elif math.isnan(age):
        level, message = WARN, 'waiting for the first sensor sample'
    else:
        level, message = OK, f'{rate:.0f} samples/s'
    if problem is not None:
        level = max(level, problem[0])
        message = f'{message}; {problem[1]}'
    return with_qos(level, message, incompatible_qos)


def with_qos(level: int, message: str, incompatible_qos: int) -> tuple[int, str]:
    """(level, message) with incompatible-QoS peers noted: at least WARN while there are any."""
    if not incompatible_qos:
        return level, message
    return max(level, WARN), f'{message}; incompatible QoS with {incompatible_qos} peer(s)'


class CommandHealth:
    """The preload controller's commands over a /diagnostics reporting window (pure): what they were,
    the last notable ones, and the level they make. The node feeds it every command."""

    def __init__(self) -> None:
        self.window = dict.fromkeys(('bad', 'held', 'limits', 'saturated', 'errors', 'old_regime'), 0)
        self.bad_samples = 0
        self.held = 0
        self.last_problem = self.last_held = self.last_limit = ''
        self.severe = False

    def reset_window(self) -> None:
        for key in self.window:
            self.window[key] = 0

    def count(self, command, problem: str | None, *, saturated: bool, old_regime: bool) -> bool:
        """Count one command; True when it may change a status level (the first of a kind in the
        window, entering or leaving an ERROR hold, the window's first controller error)."""
        window = self.window
        notable = False
        if problem is not None:
            self.bad_samples += 1
            window['bad'] += 1
            notable |= window['bad'] == 1
            self.last_problem = problem
        status = command.status
        if status.held:
            self.held += 1
            window['held'] += 1
            notable |= window['held'] == 1
            self.last_held = f'{command.text} ({problem})' if problem else command.text
        elif status.model_limit:
            window['limits'] += 1
            notable |= window['limits'] == 1
            self.last_limit = command.text
        for kind, happened in (('saturated', saturated), ('old_regime', old_regime)):
            if happened:
                window[kind] += 1
                notable |= window[kind] == 1
        if status.severe != self.severe:
            self.severe = status.severe
            notable = True
        return notable or window['errors'] == 1

    def level(self, command, *, thrust_max: float, regimes_received: int, default_regime: str,
              clock_mismatch: bool) -> tuple[int, str]:
        """The thrust-command health: ERROR while holding on a stale reading or a controller error,
        WARN for holds, model limits, saturation or regime trouble in the window."""
        window = self.window
        if command is None:
            return WARN, 'no sensor sample answered yet'
        level, notes = OK, []
        if command.status.severe:
            level = ERROR
            notes.append(command.text)
            if clock_mismatch:
                notes.append('sample stamps and the node clock differ by years: is use_sim_time set?')
        if window['errors']:
            level = ERROR
            notes.append(f'{window["errors"]} controller error(s) in the window')
        for kind, note in (('held', f'command(s) held (last: {self.last_held})'),
                           ('limits', f'command(s) at a model limit (last: {self.last_limit})'),
                           ('saturated', f'command(s) saturated at thrust_max {thrust_max:g} N')):
            if window[kind]:
                level = max(level, WARN)
                notes.append(f'{window[kind]} {note}')
        if regimes_received == 0:
            level = max(level, WARN)
            notes.append(f'no regime received yet: controlling as {default_regime}')
        elif window['old_regime']:
            level = max(level, WARN)
            notes.append(f'{window["old_regime"]} sample(s) served with a regime older than stale_timeout '
                         f'(detector silent or behind?)')
        message = '; '.join(notes) if notes else f'{command.status.value}: {command.thrust:.3f} N'
        return level, message
