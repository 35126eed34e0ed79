"""Pairing sensor samples with the regimes the detector gave them, by stamp (pure, no rclpy).

`RegimeBuffer` keeps the last `size` regimes by exact integer-nanosecond stamp. A sample takes the
regime of its own stamp when it has arrived, else the latest at or before its stamp, else the
newest, else the default (the detector's initial state); which of these it was is counted, and the
age of the regime used is kept. A regime may carry a payload (what the detector identified), which
the pairing hands over with it (`payload`), so that a sample's inputs come from one message.
"""
from __future__ import annotations

import math
from collections import OrderedDict

from tdrive_control.model.regimes import Regime

REGIME_BUFFER = 64
"""Regimes kept for pairing (64 ms at 1 kHz)."""
DEFAULT_REGIME = Regime.UNLOADED
"""The regime before any has arrived: the detector's initial state."""


class RegimeBuffer:
    """Regimes by stamp, and the counts of how samples were paired with them.

    Parameters
    ----------
    size
        Regimes kept; the oldest goes first.
    default
        The regime of a sample when none has arrived.

    """

    def __init__(self, size: int = REGIME_BUFFER, default: Regime = DEFAULT_REGIME) -> None:
        self.size = size
        self.default = default
        self._regimes: OrderedDict[int, tuple[Regime, object]] = OrderedDict()
        self.received = 0
        self.matched = self.latest = self.none = 0
        self.age = math.nan
        """Stamp of the sample minus stamp of the regime it was given (s); NaN with the default."""
        self.payload: object = None
        """The payload of the regime the last pairing gave (None with the default)."""

    def __contains__(self, key: int) -> bool:
        return key in self._regimes

    def add(self, key: int, regime: Regime, payload: object = None) -> None:
        """The regime of the sample stamped `key` (ns), with its payload."""
        regimes = self._regimes
        regimes[key] = (regime, payload)
        regimes.move_to_end(key)
        if len(regimes) > self.size:
            regimes.popitem(last=False)
        self.received += 1

    def regime_for(self, key: int | None) -> Regime:
        """The regime for the stamp `key` (ns); counts the kind of pairing and sets `age`. None: the default."""
        regimes = self._regimes
        entry = regimes.get(key)
        if entry is not None:
            self.matched += 1
            self.age = 0.0
            regime, self.payload = entry
            return regime
        if not regimes or key is None:
            self.none += 1
            self.age = math.nan
            self.payload = None
            return self.default
        self.latest += 1
        stamp = next((s for s in reversed(regimes) if s <= key), None)
        if stamp is None:
            stamp = next(reversed(regimes))
        self.age = (key - stamp) * 1e-9
        regime, self.payload = regimes[stamp]
        return regime
