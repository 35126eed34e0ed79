"""Throttled logging that is cheap when it suppresses: for the per-sample paths of the nodes.

rclpy's ``throttle_duration_sec`` identifies its call site with `inspect` (a stat of the source file)
on every call, before it decides to suppress the message: measured here at 1 kHz, a controller
holding on every sample spent a third of its CPU in those suppressed warnings, fell behind its
input, and so kept holding. This checks the steady clock first and calls the logger at most once a
period per call site.
"""
from __future__ import annotations

import time

THROTTLE_PERIOD_S = 1.0


class ThrottledLog:
    """``log.warning('site', text)``: `text` reaches the node's logger at most once a period per site."""

    def __init__(self, logger, period_s: float = THROTTLE_PERIOD_S):
        self._logger = logger
        self._period_ns = int(period_s * 1e9)
        self._next_ns: dict[str, int] = {}

    def warning(self, site: str, text: str) -> bool:
        return self._emit(site, text, self._logger.warning)

    def error(self, site: str, text: str) -> bool:
        return self._emit(site, text, self._logger.error)

    def _emit(self, site: str, text: str, emit) -> bool:
        now = time.monotonic_ns()
        if now < self._next_ns.get(site, 0):
            return False
        self._next_ns[site] = now + self._period_ns
        emit(text)
        return True
