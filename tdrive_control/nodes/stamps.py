"""Stamps: builtin_interfaces/Time to and from integer nanoseconds and float seconds.

Integer nanoseconds are exact and pair messages by stamp; float seconds are what the pure code
takes. The readers take any object with ``sec`` and ``nanosec`` (rclpy's messages and rosbags'
alike); the writers make a builtin_interfaces/Time.
"""
from __future__ import annotations

from builtin_interfaces.msg import Time

NS_PER_S = 1_000_000_000


def stamp_ns(stamp) -> int:
    """A stamp as integer nanoseconds (exact)."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def stamp_seconds(stamp) -> float:
    """A stamp as float seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def seconds_ns(seconds: float) -> int:
    """Float seconds as the integer nanoseconds of their stamp (rounded, as `time_from_seconds`)."""
    return int(round(seconds * 1e9))


def time_from_ns(ns: int) -> Time:
    """Integer nanoseconds as a builtin_interfaces/Time."""
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def time_from_seconds(seconds: float) -> Time:
    """Float seconds as a builtin_interfaces/Time, rounded to the nanosecond."""
    return time_from_ns(seconds_ns(seconds))
