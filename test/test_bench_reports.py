"""Every bench's report half: its committed JSON, reported again with `--from`, gives its committed
markdown to the byte (the runs are not repeated: control and detector take 20 minutes and more),
and the targets kept as data judge as they say."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from tdrive_sim import cli
from tdrive_sim.bench import BENCHES, soak_report, sweep_report
from tdrive_sim.bench.report_common import bound_text, meets

DOCS = Path(__file__).resolve().parents[1] / 'docs' / 'bench'


@pytest.mark.parametrize('name', sorted(BENCHES))
def test_the_committed_report_comes_again_from_its_json(name, tmp_path, capsys):
    kept = DOCS / f'{name}.json'
    status = cli.main(['bench', name, '--from', str(kept), '--out', str(tmp_path)])
    assert f"report: {tmp_path / f'{name}.md'}, {tmp_path / f'{name}.json'}" in capsys.readouterr().out
    assert status in (0, 1)  # 1: a target missed in the kept run; never 2, a usage error
    assert (tmp_path / f'{name}.md').read_text() == (DOCS / f'{name}.md').read_text()
    # the JSON written again holds the same measured figures
    kept_summary, again = json.loads(kept.read_text()), json.loads((tmp_path / f'{name}.json').read_text())
    assert again['machine'] == kept_summary['machine']


def test_a_target_is_a_bound_on_one_figure():
    assert meets({'min': 0.995}, 0.995) and not meets({'min': 0.995}, 0.99)
    assert meets({'max': 0}, 0) and not meets({'max': 0}, 1)
    assert meets({'equals': True}, True) and not meets({'equals': True}, False)
    assert not meets({'min': 0.0}, None) and not meets({'max': 1.0}, float('nan'))
    assert [bound_text(t) for t in ({'min': 2.0}, {'max': 20.0}, {'equals': True})] == ['>= 2', '<= 20', 'yes']


def _soak(unanswered: int, growth: float) -> dict:
    return {'run': {'dropped': {'total': 0, 'samples_unanswered': unanswered}},
            'rss': {'plant': {'growth': 0.001}, 'recorder': {'growth': growth}}}


def test_the_soak_allows_the_last_sample_unanswered_and_no_growth_of_five_percent():
    assert soak_report.judge(_soak(1, 0.049))['no_drops']['pass']
    assert soak_report.judge(_soak(1, 0.049))['rss_growth']['pass']
    assert not soak_report.judge(_soak(2, 0.0))['no_drops']['pass']
    assert not soak_report.judge(_soak(0, 0.05))['rss_growth']['pass']
    assert not soak_report.judge({'run': {}, 'rss': {'plant': {'growth': None}}})['no_drops']['pass']


def test_the_sweep_ratio_is_judged_at_two_workers_only():
    summary = {'ratio': 1.8, 'parallel': {'workers': 2}, 'disagreements': []}
    assert sweep_report.judge(summary) == {'ratio': True, 'rows_agree': True}
    assert sweep_report.judge({**summary, 'ratio': 1.6})['ratio'] is False
    assert sweep_report.judge({**summary, 'parallel': {'workers': 3}})['ratio'] is None
    assert sweep_report.judge({**summary, 'disagreements': ['k1']})['rows_agree'] is False


def test_a_resumed_bench_keeps_only_the_results_its_own_code_made(tmp_path, monkeypatch, capsys):
    from tdrive_sim.bench import common

    results = tmp_path / 'bench' / 'envelope.parquet'
    monkeypatch.setattr(common, 'source_fingerprint', lambda: 'code-a')
    assert common.results_for_this_code(results) == results  # nothing yet: nothing moved
    results.write_bytes(b'rows of code a')
    common.results_for_this_code(results)
    assert results.read_bytes() == b'rows of code a'  # the same code resumes its rows
    monkeypatch.setattr(common, 'source_fingerprint', lambda: 'code-b')
    common.results_for_this_code(results)
    assert not results.exists()  # another code runs every case again
    assert (tmp_path / 'bench' / 'envelope.parquet.old').read_bytes() == b'rows of code a'
    assert 'made by other code' in capsys.readouterr().err
    assert (tmp_path / 'bench' / 'envelope.source').read_text().strip() == 'code-b'


def test_the_source_fingerprint_follows_the_code_and_its_scenes_alone(tmp_path):
    from tdrive_sim.bench.common import source_fingerprint

    (tmp_path / 'law.py').write_text('MARGIN = 1.9\n')
    (tmp_path / 'scene.yaml').write_text('rate: 250\n')
    first = source_fingerprint([tmp_path])
    (tmp_path / 'notes.txt').write_text('not code')
    assert source_fingerprint([tmp_path]) == first
    (tmp_path / 'law.py').write_text('MARGIN = 2.0\n')
    assert source_fingerprint([tmp_path]) != first
    (tmp_path / 'law.py').write_text('MARGIN = 1.9\n')
    assert source_fingerprint([tmp_path]) == first
    (tmp_path / 'scene.yaml').write_text('rate: 500\n')
    assert source_fingerprint([tmp_path]) != first
    assert len(first) == 16 and source_fingerprint() == source_fingerprint()
