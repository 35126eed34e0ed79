"""One ROS graph for a test: its own rclpy Context on its own domain, a probe node that keeps what it
receives, the nodes under test, and one executor (the nodes' own: EventsExecutor).

The executor spins in the test's thread while the test waits (`spin_until`), or on a thread of its
own after `start` (then `spin_until` waits on the callbacks). Every wait is bounded and fails with
what it waited for; `close` stops the executor, destroys the nodes and the context. The fixture
`ros_graphs` in conftest.py makes graphs on the test's domain and checks that none leaves a thread.
"""
from __future__ import annotations

import os
import threading
import time
from typing import Callable

import rclpy
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from tdrive_control.nodes.ros_executor import make_executor, spin_in_slices

WAIT_S = 20.0
"""Bound of any wait (the machine is shared); a pass takes far less."""
SLICE_S = 0.01
"""Seconds the executor spins between two looks at a wait's condition (a slice: the EventsExecutor
takes what arrives in it without returning to Python)."""


def pid_gone(pid: int) -> bool:
    """Whether no process has the id `pid` any more."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def stack_alive(stack) -> Callable[[], None]:
    """A `spin_until` check that fails, with its log, when a process of `stack` (an
    `tdrive_sim.orchestrate.Stack`) exited with an error it was not stopped or killed for."""
    def check() -> None:
        dead = [c for c in stack.children.values() if c.returncode not in (None, 0)
                and 'SIGKILL' not in c.stop_signals and not getattr(c, 'killed', False)]
        assert not dead, '; '.join(f'{c.name} exited with {c.returncode}:\n{c.log_tail()}' for c in dead)
    return check


class RosGraph:
    """A context on `domain_id`, a probe node in `namespace`, the nodes under test and one executor.

    Parameters
    ----------
    domain_id
        The ROS domain of this graph alone.
    namespace
        The probe's namespace (and the nodes' under test, where a test puts them there).
    wait_s
        The bound of a wait that names none.

    """

    def __init__(self, domain_id: int, namespace: str = '', wait_s: float = WAIT_S) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.domain_id = domain_id
        self.namespace = namespace
        self.wait_s = wait_s
        self.condition = threading.Condition()
        self.got: dict[str, list] = {}
        self.subscriptions: dict[str, object] = {}
        self.arrival: dict[str, list[float]] = {}
        """Monotonic receive time of each message, by topic."""
        self.spin_error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._stop = Future()
        self.executor = make_executor(self.context)
        self.probe = Node('probe', namespace=namespace, context=self.context)
        self.nodes: list[Node] = []
        self.add(self.probe)

    # --- the probe and the nodes ------------------------------------------------------------------

    def add(self, node: Node) -> Node:
        """A node under test, spun by this graph's executor and destroyed with it."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def subscribe(self, topic: str, cls, qos, callback: Callable | None = None, key: str | None = None) -> list:
        """Keep every message of `topic` (in `got[key]`, by default `got[topic]`; returned) and its
        arrival time; then `callback(msg)`, if given."""
        key = topic if key is None else key
        into, times = self.got.setdefault(key, []), self.arrival.setdefault(key, [])

        def keep(msg) -> None:
            with self.condition:
                into.append(msg)
                times.append(time.monotonic())
                self.condition.notify_all()
            if callback is not None:
                callback(msg)
        self.subscriptions[key] = self.probe.create_subscription(cls, topic, keep, qos)
        return into

    def statuses(self, name: str, start: int = 0, topic: str = '/diagnostics') -> list:
        """(index of the message, status) of every status named `name` on `topic` from message `start`."""
        return [(i, s) for i, m in enumerate(self.got.get(topic, [])[start:], start) for s in m.status
                if s.name == name]

    def diagnostic(self, name: str, predicate, what: str, timeout: float | None = None, topic: str = '/diagnostics'):
        """The first status named `name` on `topic` (received so far or later) that satisfies predicate."""
        return self.spin_until(lambda: next((s for _, s in self.statuses(name, topic=topic) if predicate(s)), None),
                               what, timeout)

    # --- waiting ----------------------------------------------------------------------------------

    def start(self) -> None:
        """Spin the executor on a thread of its own from now on."""
        self._thread = threading.Thread(target=self._spin, name='ros-graph-spin', daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            spin_in_slices(self.executor, self.context, self._stop)
        except BaseException as error:  # a callback raised: the waits fail at once, naming it
            with self.condition:
                self.spin_error = error
                self.condition.notify_all()
            raise

    def spin_until(self, predicate, what, timeout: float | None = None, check: Callable[[], None] | None = None):
        """Spin (or, after `start`, wait) until predicate() is truthy and return it; fail after
        `timeout` s (default `wait_s`) naming `what` (a string or a callable making one). `check()`
        runs between looks (it may fail the wait, e.g. when a process of the stack died)."""
        timeout = self.wait_s if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while True:
            result = predicate()
            if result:
                return result
            if check is not None:
                check()
            assert self.spin_error is None, f'the executor stopped on {self.spin_error!r}'
            assert time.monotonic() < deadline, \
                f'timed out after {timeout} s waiting for {what() if callable(what) else what}'
            self._pause(SLICE_S)

    def spin_for(self, seconds: float) -> None:
        """Spin for `seconds` of wall time (only where the test is about wall time passing)."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self._pause(min(SLICE_S, left))

    def _pause(self, seconds: float) -> None:
        if self._thread is None:
            self.executor.spin_until_future_complete(self._stop, timeout_sec=seconds)
        else:
            with self.condition:
                self.condition.wait(timeout=seconds)

    # --- parameter services -----------------------------------------------------------------------

    def call(self, node: Node, service_type, service: str, request):
        """The answer of `node`'s `service` to `request`."""
        client = self.probe.create_client(service_type, f'{node.get_fully_qualified_name()}/{service}')
        try:
            self.spin_until(client.service_is_ready, f'service {service}')
            future = client.call_async(request)
            self.spin_until(future.done, f'the answer of {service}')
            return future.result()
        finally:
            self.probe.destroy_client(client)

    def set_parameter(self, node: Node, parameter: Parameter):
        """The result of setting `parameter` on `node` through its service, as another process would."""
        request = SetParameters.Request(parameters=[parameter.to_parameter_msg()])
        return self.call(node, SetParameters, 'set_parameters', request).results[0]

    def get_parameter(self, node: Node, name: str):
        """`node`'s parameter `name` (a ParameterValue) through its service."""
        return self.call(node, GetParameters, 'get_parameters', GetParameters.Request(names=[name])).values[0]

    # --- the end ----------------------------------------------------------------------------------

    def close(self) -> bool:
        """Stop the executor, destroy the nodes and the context; whether all of it stopped."""
        if not self._stop.done():
            self._stop.set_result(True)
        if self._thread is not None:
            self.executor.wake()
            self._thread.join(timeout=10)
            assert not self._thread.is_alive(), 'the executor thread did not stop'
        stopped = self.executor.shutdown(timeout_sec=10.0)
        for node in reversed(self.nodes):
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        stopped = stopped and not self.context.ok()
        self.context.destroy()
        return stopped
