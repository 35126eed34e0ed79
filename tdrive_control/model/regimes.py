"""The friction regimes of the drive wheel and the paper's stage numbers (docs/model.md, "Regimes and stages").

The paper numbers six stages of one inter-stage transition; stages 4 and 6 are the same regime
(steady rolling on a continuous surface) on tubes of different diameter.
"""
from __future__ import annotations

import enum


class Regime(str, enum.Enum):
    """A friction regime; its value is the name used on topics, in bags and in summaries."""

    UNLOADED = 'unloaded'
    STATIC = 'static'
    SLIDING = 'sliding'
    STEADY_ROLLING = 'steady_rolling'
    TRANSITIONAL_ROLLING = 'transitional_rolling'

    @property
    def paper_stages(self) -> tuple[int, ...]:
        """The paper's stage numbers of this regime."""
        return PAPER_STAGES[self]

    @property
    def index(self) -> int:
        """Position in REGIMES: the row and column of a confusion matrix."""
        return REGIMES.index(self)


REGIMES: tuple[Regime, ...] = tuple(Regime)

PAPER_STAGES: dict[Regime, tuple[int, ...]] = {
    Regime.UNLOADED: (1,),
    Regime.STATIC: (2,),
    Regime.SLIDING: (3,),
    Regime.STEADY_ROLLING: (4, 6),
    Regime.TRANSITIONAL_ROLLING: (5,),
}


def regime_of_stage(stage: int) -> Regime:
    """The regime of a paper stage number.

    Parameters
    ----------
    stage : int
        The paper's stage, 1 to 6.

    Returns
    -------
    Regime
        Its regime (stages 4 and 6 are both steady rolling).

    Raises
    ------
    ValueError
        `stage` is not one of 1-6.

    """
    for regime, stages in PAPER_STAGES.items():
        if stage in stages:
            return regime
    raise ValueError(f'stage must be an integer from 1 to 6, got {stage!r}')
