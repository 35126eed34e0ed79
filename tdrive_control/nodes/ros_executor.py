"""The process shell of every tdrive node: how it starts (`node_main`), the executor it spins and
how it spins it.

`rclpy.experimental.EventsExecutor` was measured far cheaper than the SingleThreadedExecutor
(docs/design.md, "Executor": 86k against 7.2k messages/s); the latter is the fall-back if the
former cannot be made.
rclpy 7.1.6's EventsExecutor, spun without a timeout (`spin()`, or `spin_until_future_complete`
without one), fires a periodic timer once and then not again unless some other event wakes it; spun
with a timeout it keeps time. So every node spins on a future in short slices.
"""
from __future__ import annotations

import re
import signal
import sys
import threading
import time
from typing import Callable

import rclpy
import rclpy.executors
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.utilities import remove_ros_args

from tdrive_control.parameters import ParameterError

SPIN_SLICE_S = 0.5
DRAIN_SLICE_S = 0.1
DRAIN_MAX_S = 2.0
GRAPH_POLL_PERIOD = 0.02
"""Wall seconds between looks at the graph while a node waits for its peers (`GraphWait`)."""

steady_ns = time.monotonic_ns
"""Now on rclpy's STEADY_TIME clock (rcutils reads CLOCK_MONOTONIC, as this does), in integer ns,
without the Time object `Clock.now()` makes: the nodes read it several times a sample, where 5 us
a call adds up at 1 kHz. The steady-clock timers stay rclpy's."""


def make_executor(context=None):
    """`EventsExecutor` (far cheaper here); `SingleThreadedExecutor` if it cannot be made."""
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


def drain_queued(executor, context, count: Callable[[], int]) -> None:
    """Spin in DRAIN_SLICE_S slices while `count()` grows, at most DRAIN_MAX_S."""
    deadline = time.monotonic() + DRAIN_MAX_S
    before = -1
    while context.ok() and time.monotonic() < deadline and count() != before:
        before = count()
        executor.spin_until_future_complete(Future(), timeout_sec=DRAIN_SLICE_S)


def wait_for_acks(publishers, timeout_s: float = 1.0) -> None:
    """Before exiting: wait, at most `timeout_s` each, until the reliable readers of `publishers`
    acknowledged what they published."""
    for publisher in publishers:
        try:
            publisher.wait_for_all_acked(Duration(seconds=timeout_s))
        except Exception:  # noqa: BLE001 - the context may be going down already: nothing to wait for
            return


class GraphWait:
    """Before a node starts: look at `ready()` every GRAPH_POLL_PERIOD of steady time until it holds
    or `timeout_s` has passed, then call `then(ready)` once, from the executor (rclpy has no graph
    event for a match, so every waiting node polls). `ready` reads what only this node knows, such
    as its writers' matched readers (docs/design.md, "QoS")."""

    def __init__(self, node, ready: Callable[[], bool], timeout_s: float, then: Callable[[bool], None]):
        self._ready, self._then = ready, then
        self._deadline_ns = steady_ns() + int(timeout_s * 1e9)
        self.done = False
        self._timer = node.create_timer(GRAPH_POLL_PERIOD, self._look, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _look(self) -> None:
        if self.done:  # a tick already queued when the wait ended
            return
        ready = self._ready()
        if not ready and steady_ns() < self._deadline_ns:
            return
        self.done = True
        self._timer.cancel()  # called from its own callback: cancel, not destroy
        self._then(ready)


def one_line(error: BaseException) -> str:
    """An rcl error's first line without its source locations (', at /path/file.c:123')."""
    text = (str(error) or repr(error)).splitlines()[0]
    return re.sub(r', at [^,]*:\d+', '', text)


def node_main(parser, args: list[str] | None, make_node: Callable[[Future], object], *,
              start_errors: tuple[type[BaseException], ...] = (ParameterError,),
              on_stop: Callable[[object], None] | None = None,
              exit_code: Callable[[Future, object], int] | None = None,
              drain: Callable[[object], int] | None = None) -> int:
    """The body of a node's main(). --help and bad arguments from `parser` (the non-ROS arguments);
    a start-up error (rcl refusing the ROS arguments, ROS not starting, one of `start_errors` from
    `make_node(stop)`) is one line on stderr and exit status 2. `make_node` may make a tuple of nodes:
    they then share the one executor (a composed process). Then the node spins until SIGINT or
    SIGTERM, or until something completes `stop` (the plant at its end). Not rclpy's signal handlers:
    they raise KeyboardInterrupt inside whichever callback runs (the plant's 1 kHz timer, a bag
    write), which the EventsExecutor reports as a FATAL callback exception; ours complete `stop` and
    the spin returns between callbacks. With `drain` (a count of messages taken) the executor then
    spins on while that count grows (at most DRAIN_MAX_S): a reader that fell behind (the recorder)
    takes what DDS still queues for it instead of losing it. At the end `on_stop(node)` (metrics, a bag closed), the
    executor and the node are shut down, and the status is `exit_code(stop, node)` (default 0)."""
    prog = parser.prog
    argv = list(sys.argv if args is None else args)
    try:
        cli_args = remove_ros_args(args=argv)[1:]
    except Exception as error:  # noqa: BLE001 - rcl rejects the ROS arguments (e.g. an unreadable params file)
        print(f'{prog}: {one_line(error)}', file=sys.stderr)
        return 2
    parser.parse_args(cli_args)  # --help exits 0; an unknown argument exits 2 with the usage
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as error:  # noqa: BLE001
        print(f'{prog}: cannot start ROS: {one_line(error)}', file=sys.stderr)
        return 2
    stop = Future()

    def on_signal(signum, frame):  # noqa: ARG001
        if not stop.done():
            stop.set_result(signum)

    # signal handlers belong to the main thread (a main() run on another thread, as a test may, is
    # stopped by a shutdown of the context instead)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = ({sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
                if in_main_thread else {})
    node = executor = None
    try:
        try:
            node = make_node(stop)
        except start_errors as error:
            print(f'{prog}: {one_line(error)}', file=sys.stderr)
            return 2
        nodes = node if isinstance(node, tuple) else (node,)
        executor = make_executor()
        for one in nodes:
            executor.add_node(one)
        spin_in_slices(executor, nodes[0].context, stop)
        if drain is not None:
            drain_queued(executor, nodes[0].context, lambda: drain(node))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        try:
            if node is not None and on_stop is not None:
                on_stop(node)
        finally:
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
            for one in (node if isinstance(node, tuple) else (node,)):
                if one is not None:
                    one.destroy_node()
            rclpy.try_shutdown()
    return exit_code(stop, node) if exit_code is not None else 0
