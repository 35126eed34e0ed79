"""The regimes and the paper's stage numbers (tdrive_control/model/regimes.py; docs/model.md, "Regimes and stages")."""
import pytest

from tdrive_control.model.regimes import PAPER_STAGES, REGIMES, Regime, regime_of_stage


@pytest.mark.parametrize('stage, regime', [
    (1, Regime.UNLOADED), (2, Regime.STATIC), (3, Regime.SLIDING), (4, Regime.STEADY_ROLLING),
    (5, Regime.TRANSITIONAL_ROLLING), (6, Regime.STEADY_ROLLING)])
def test_each_paper_stage_has_its_regime(stage, regime):
    assert regime_of_stage(stage) is regime
    assert stage in regime.paper_stages


def test_every_stage_belongs_to_one_regime_and_every_regime_to_a_stage():
    stages = sorted(stage for regime in REGIMES for stage in PAPER_STAGES[regime])
    assert stages == [1, 2, 3, 4, 5, 6]
    assert set(PAPER_STAGES) == set(REGIMES)


def test_the_index_is_the_position_and_the_value_the_published_name():
    assert [regime.index for regime in REGIMES] == list(range(5))
    names = ['unloaded', 'static', 'sliding', 'steady_rolling', 'transitional_rolling']
    assert [regime.value for regime in REGIMES] == names
    assert Regime('steady_rolling') is Regime.STEADY_ROLLING


@pytest.mark.parametrize('stage', [0, 7, -1])
def test_a_stage_outside_1_to_6_is_a_one_line_error(stage):
    with pytest.raises(ValueError, match=rf'^stage must be an integer from 1 to 6, got {stage}$'):
        regime_of_stage(stage)
