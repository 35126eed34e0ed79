"""`RegimeBuffer`: which regime a sample is paired with, and the counts of how (no ROS)."""
from __future__ import annotations

import math

from tdrive_control.model.regimes import Regime
from tdrive_control.regime_buffer import DEFAULT_REGIME, RegimeBuffer


def test_a_sample_before_any_regime_gets_the_default_and_is_counted_as_none():
    buffer = RegimeBuffer()
    assert buffer.regime_for(5) is DEFAULT_REGIME is Regime.UNLOADED
    assert (buffer.none, buffer.matched, buffer.latest) == (1, 0, 0) and math.isnan(buffer.age)


def test_a_sample_gets_the_regime_of_its_own_stamp():
    buffer = RegimeBuffer()
    buffer.add(1_000, Regime.STATIC)
    buffer.add(2_000, Regime.SLIDING)
    assert 1_000 in buffer and 3_000 not in buffer
    assert buffer.regime_for(1_000) is Regime.STATIC
    assert buffer.matched == 1 and buffer.age == 0.0 and buffer.received == 2


def test_without_its_own_a_sample_gets_the_latest_at_or_before_its_stamp_with_its_age():
    buffer = RegimeBuffer()
    buffer.add(1_000_000, Regime.STATIC)
    buffer.add(3_000_000, Regime.SLIDING)
    assert buffer.regime_for(2_000_000) is Regime.STATIC
    assert buffer.latest == 1 and math.isclose(buffer.age, 1e-3)


def test_a_sample_older_than_every_regime_gets_the_newest():
    buffer = RegimeBuffer()
    buffer.add(5_000_000, Regime.STATIC)
    buffer.add(6_000_000, Regime.STEADY_ROLLING)
    assert buffer.regime_for(1_000_000) is Regime.STEADY_ROLLING
    assert math.isclose(buffer.age, -5e-3)


def test_the_buffer_keeps_the_last_size_regimes():
    buffer = RegimeBuffer(size=3)
    for key in range(5):
        buffer.add(key, Regime.STATIC)
    assert [key in buffer for key in range(5)] == [False, False, True, True, True]
    assert buffer.received == 5


def test_the_payload_comes_with_the_regime_it_was_sent_with():
    """What the detector identified reaches the controller from the same message as the regime."""
    buffer = RegimeBuffer()
    buffer.add(10, Regime.STATIC, 1.0e6)
    buffer.add(20, Regime.STEADY_ROLLING, 1.1e6)
    assert (buffer.regime_for(10), buffer.payload) == (Regime.STATIC, 1.0e6)
    assert (buffer.regime_for(15), buffer.payload) == (Regime.STATIC, 1.0e6)  # the latest before it
    assert (buffer.regime_for(20), buffer.payload) == (Regime.STEADY_ROLLING, 1.1e6)
    assert (RegimeBuffer().regime_for(5), RegimeBuffer().payload) == (DEFAULT_REGIME, None)


def test_no_stamp_gets_the_default_even_with_regimes_kept():
    buffer = RegimeBuffer()
    buffer.add(1_000, Regime.SLIDING)
    assert buffer.regime_for(None) is DEFAULT_REGIME
    assert (buffer.none, buffer.matched, buffer.latest) == (1, 0, 0) and buffer.payload is None
