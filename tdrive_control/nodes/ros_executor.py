"""The executor every tdrive node spins, and how it spins (shared by the node shells).

`rclpy.experimental.EventsExecutor` was measured far cheaper than the SingleThreadedExecutor here
(ROS-NOTES: 86k against 7.2k messages/s); the latter is the fall-back if the former cannot be made.
rclpy 7.1.6's EventsExecutor, spun without a timeout (`spin()`, or `spin_until_future_complete`
without one), fires a periodic timer once and then not again unless some other event wakes it; spun
with a timeout it keeps time. So every node spins on a future in short slices.
"""
from __future__ import annotations

import time

import rclpy.executors
from rclpy.task import Future

SPIN_SLICE_S = 0.5

steady_ns = time.monotonic_ns
"""Now on rclpy's STEADY_TIME clock (rcutils reads CLOCK_MONOTONIC, as this does), in integer ns,
without the Time object `Clock.now()` makes: the nodes read it several times a sample, where 5 us
a call adds up at 1 kHz. The steady-clock timers stay rclpy's."""


def make_executor(context=None):
    """EventsExecutor (far cheaper here); SingleThreadedExecutor if it cannot be made."""
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    except Exception:  # noqa: BLE001 - any failure to construct it: fall back
        return rclpy.executors.SingleThreadedExecutor(context=context)


def spin_in_slices(executor, context, stop: Future | None = None, slice_s: float = SPIN_SLICE_S) -> None:
    """Spin until the context shuts down or `stop` completes, in slices of `slice_s` seconds."""
    stop = Future() if stop is None else stop
    while context.ok() and not stop.done():
        executor.spin_until_future_complete(stop, timeout_sec=slice_s)
