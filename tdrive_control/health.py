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
