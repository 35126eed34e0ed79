"""The report of a sweep's results table: deploy rate, slips, thrust and accuracy against each swept
parameter, as one plot per parameter (PNG) and report.md with the same figures as tables.

A swept parameter is a column of the cases (not a figure, not `key`, `scene`, `replicate`,
`sensors.seed` or `worker`) with more than one value. Its values are grouped as they are when there
are at most `MAX_GROUPS` of them, else into `BINS` bins of equal width. Rows with status `error` are
counted, and left out of the figures.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from tdrive_sim.sweep import CASE_FIELDS, FIGURES, ROW_FIELDS, SEED

MAX_GROUPS = 12
BINS = 8
NOT_SWEPT = set(CASE_FIELDS) | set(FIGURES) | set(ROW_FIELDS) | {SEED}


def swept_parameters(frame) -> list[str]:
    """The swept parameters of a results table.

    Parameters
    ----------
    frame : pandas.DataFrame
        The results table.

    Returns
    -------
    list of str
        The columns of the cases (module docstring) that take more than one value, in column order.

    """
    return [name for name in frame.columns if name not in NOT_SWEPT and frame[name].nunique(dropna=True) > 1]


def _groups(frame, name: str):
    """(label, x, rows) per group of the parameter's values, in order; x is None for a value that is not a number."""
    import pandas as pd

    values = frame[name]
    numeric = pd.api.types.is_numeric_dtype(values) and not pd.api.types.is_bool_dtype(values)
    if not numeric or values.nunique() <= MAX_GROUPS:
        ordered = sorted(values.dropna().unique(), key=lambda v: (not numeric, v if numeric else str(v)))
        return [(f'{v:g}' if numeric else str(v), float(v) if numeric else None, frame[values == v])
                for v in ordered]
    bins = pd.cut(values, BINS)
    return [(f'{interval.left:.4g}-{interval.right:.4g}', float(interval.mid), frame[bins == interval])
            for interval in bins.cat.categories if (bins == interval).any()]


def _figures(rows) -> dict[str, Any]:
    def mean(column: str) -> float | None:
        value = rows[column].mean() if column in rows and len(rows) else math.nan
        return None if math.isnan(value) else float(value)

    return {'cases': int(len(rows)),
            'deploy_rate': float((rows['status'] == 'deployed').mean()) if len(rows) else None,
            'slip_events': mean('slip_events'), 'thrust_mean_N': mean('thrust_mean_N'),
            'thrust_max_N': mean('thrust_max_N'), 'regime_accuracy': mean('regime_accuracy')}


def parameter_table(frame, name: str) -> list[dict[str, Any]]:
    """The figures of a results table against one swept parameter.

    Parameters
    ----------
    frame : pandas.DataFrame
        The results table.
    name : str
        The parameter (a column).

    Returns
    -------
    list of dict
        One entry per group of its values: ``value`` (the label), ``x`` (the value or the bin's middle;
        None for a value that is not a number), and the figures of the group's finished cases (``cases``,
        ``deploy_rate``, ``slip_events``, ``thrust_mean_N``, ``thrust_max_N``, ``regime_accuracy``).

    """
    finished = frame[frame['status'] != 'error']
    return [{'value': label, 'x': x, **_figures(rows)}
            for label, x, rows in _groups(finished, name)]


def _plot(table: list[dict], name: str, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    x = [entry['x'] if entry['x'] is not None else k for k, entry in enumerate(table)]
    panels = (('deploy_rate', 'deploy rate'), ('slip_events', 'slip events per case'),
              ('thrust_mean_N', 'thrust (N): mean, and max dashed'), ('regime_accuracy', 'regime accuracy'))
    figure, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for axis, (key, title) in zip(axes.flat, panels):
        axis.plot(x, [entry[key] if entry[key] is not None else math.nan for entry in table], 'o-')
        if key == 'thrust_mean_N':
            axis.plot(x, [entry['thrust_max_N'] if entry['thrust_max_N'] is not None else math.nan
                          for entry in table], 'o--')
        axis.set_title(title)
        axis.grid(True, alpha=0.3)
    for axis in axes[1]:
        axis.set_xlabel(name)
        if all(entry['x'] is None for entry in table):
            axis.set_xticks(x, [entry['value'] for entry in table])
    figure.suptitle(f'sweep: figures against {name} (finished cases; error rows left out)')
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def _cell(value: Any, digits: str) -> str:
    return '-' if value is None else format(value, digits)


def _table_row(e: dict[str, Any]) -> str:
    cells = [e['value'], e['cases'], _cell(e['deploy_rate'], '.0%'), _cell(e['slip_events'], '.2f'),
             _cell(e['thrust_mean_N'], '.1f'), _cell(e['thrust_max_N'], '.1f'), _cell(e['regime_accuracy'], '.4f')]
    return '| ' + ' | '.join(str(cell) for cell in cells) + ' |'


def _markdown(results: Path, frame, tables: dict[str, list[dict]]) -> str:
    errors = frame[frame['status'] == 'error']
    lines = [f'# Sweep report: {results.name}', '',
             f'{len(frame)} cases, {len(errors)} with status error (left out of the figures); statuses: '
             + ', '.join(f'{status} {count}' for status, count in frame['status'].value_counts().sort_index().items()),
             '']
    for name, table in tables.items():
        lines += [f'## {name}', '', f'![{name}]({_file_name(name)})', '',
                  '| value | cases | deploy rate | slip events | thrust mean (N) | thrust max (N) | accuracy |',
                  '|---|---|---|---|---|---|---|']
        lines += [_table_row(entry) for entry in table]
        lines.append('')
    return '\n'.join(lines)


def _file_name(name: str) -> str:
    return name.replace('.', '_').replace('/', '_') + '.png'


def write_report(results: Path, out: Path) -> dict[str, Any]:
    """Plots and report.md of a results table.

    Parameters
    ----------
    results : Path
        The results table (Parquet) of `tdrive sweep`.
    out : Path
        The report's directory (made if missing).

    Returns
    -------
    dict
        `cases`, `errors`, `swept` (the parameters) and `tables` (`parameter_table` of each).

    """
    import pandas as pd

    frame = pd.read_parquet(results)
    if 'status' not in frame.columns or 'key' not in frame.columns:
        raise ValueError('not a sweep results table (no key and status columns)')
    swept = swept_parameters(frame)
    out.mkdir(parents=True, exist_ok=True)
    tables = {name: parameter_table(frame, name) for name in swept}
    for name, table in tables.items():
        _plot(table, name, out / _file_name(name))
    (out / 'report.md').write_text(_markdown(results, frame, tables) + '\n', encoding='utf-8')
    return {'results': str(results), 'cases': int(len(frame)), 'errors': int((frame['status'] == 'error').sum()),
            'swept': swept, 'tables': tables}
