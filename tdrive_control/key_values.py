"""How the nodes write a value into a diagnostic KeyValue (pure, no rclpy): one spelling for every reader."""
from __future__ import annotations

from typing import Any


def fmt(value: Any) -> str:
    """A value for a KeyValue: floats with repr (they read back exactly), booleans as true/false, the rest with str."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    try:
        return repr(float(value))  # numpy scalars
    except (TypeError, ValueError):
        return str(value)
