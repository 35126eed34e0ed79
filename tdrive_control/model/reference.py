"""The paper's reference data (docs/model.md, "Reference data"), for comparison and fitting only.

Nothing computes an output from these numbers: the contact law is fitted to Table 1 here
(`contact.fit_table1`), and the closed-loop runs are scored against it.
"""
from __future__ import annotations

from typing import NamedTuple


class Table1Row(NamedTuple):
    """One stage of Table 1: speed (mm/s), radial preload (N), embedment (mm)."""

    speed_mm_s: float
    preload_N: float
    embedment_mm: float


TABLE1: dict[int, Table1Row] = {
    2: Table1Row(4.8206, 38.6421, 3.5557),
    3: Table1Row(4.0791, 34.6373, 3.2844),
    4: Table1Row(5.8134, 32.0228, 3.1646),
    5: Table1Row(6.6029, 43.2857, 4.3584),
    6: Table1Row(7.8109, 39.6113, 3.5859),
}
"""Table 1 of the paper: prototype, 60 N load, extreme values per stage, mean of 40 runs."""

TABLE1_FIT_STAGES = (2, 3, 4, 6)
"""Stages on the wall contact; stage 5 bears on the step's edge and is the outlier."""

ADAMS_PRELOAD_PEAKS_N = (150.0, 118.4, 96.3)
"""ADAMS run, one layer of three wheels: radial-preload peaks at the three transitions."""

ADAMS_TRANSITION_TIMES_S = (1.0, 2.5, 4.0)

THEORY_MAX_PRELOAD_N = 180.0
"""Fig. 13: the model's largest radial preload through a transition (a layer of three wheels)."""

WHEELS_PER_LAYER = 3
