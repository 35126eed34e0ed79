"""The stage detector's learned peer: gradient-boosted trees on the detector's own inputs.

Features (`FEATURE_NAMES`), per sample, from that sample and earlier ones only: for each channel of
the `Reading` (axial speed, wheel surface speed, arm angle, embedment, preload) and the slip speed
(surface less axial speed), its raw value, its causal exponential means over `SHORT` and `LONG`
seconds, and the change of each mean over `SHORT_LAG` and `LONG_LAG` seconds. Windows are in
seconds, so runs at 250 Hz and 1 kHz share one definition. `batch_features` computes them for a
whole run, `OnlineFeatures` one sample at a time (the same values). `fit` chooses the
hyperparameters (`GRID`) by GroupKFold cross-validation over the training runs and refits on all
of them; the labels are the truth's regime indices. `LearnedDetector.update(reading)` is the
streaming form a node would run. A benchmark tool: scikit-learn is the `bench` extra's dependency,
and nothing in tdrive_control imports this module.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

CHANNELS = ('axial_speed', 'surface_speed', 'arm_angle', 'embedment', 'preload', 'slip_speed')
SHORT, LONG = 0.005, 0.02
"""Time constants of the two causal means (s)."""
SHORT_LAG, LONG_LAG = 0.01, 0.02
"""Spans over which each mean's change is taken (s)."""
FEATURE_NAMES = tuple(f'{channel}_{kind}' for channel in CHANNELS
                      for kind in ('raw', 'mean_5ms', 'mean_20ms', 'change_10ms', 'change_20ms'))
GRID = {'learning_rate': (0.1, 0.3), 'max_leaf_nodes': (15, 63)}
"""Hyperparameters chosen by cross-validation; the rest are fixed (`FIXED`)."""
FIXED = {'max_iter': 100, 'min_samples_leaf': 40, 'early_stopping': False, 'random_state': 0}
FOLDS = 3
_STAMP_TOLERANCE = 1e-9


def channels(readings: np.ndarray, wheel_radius: float) -> np.ndarray:
    """Give the readings' six channels, as `CHANNELS` names them, from rows of (stamp, axial velocity,
    wheel velocity, arm angle, embedment, preload); shape (n, 6)."""
    readings = np.atleast_2d(np.asarray(readings, dtype=float))
    surface = readings[:, 2] * wheel_radius
    return np.column_stack((readings[:, 1], surface, readings[:, 3], readings[:, 4], readings[:, 5],
                            surface - readings[:, 1]))


def _smoothing(dt: float, tau: float) -> float:
    return 1.0 - math.exp(-dt / tau) if dt > 0.0 else 0.0


def _lagged(t: np.ndarray, values: np.ndarray, lag: float) -> np.ndarray:
    """Give the values at t - lag, linear between the samples around it (the first sample before the
    run has that much)."""
    at = t - lag
    index = np.clip(np.searchsorted(t, at + _STAMP_TOLERANCE, side='right') - 1, 0, max(t.size - 2, 0))
    after = np.minimum(index + 1, t.size - 1)
    span = t[after] - t[index]
    w = np.clip(np.divide(at - t[index], span, out=np.zeros_like(span), where=span > 0.0), 0.0, 1.0)[:, None]
    return values[index] + w * (values[after] - values[index])


def batch_features(t: np.ndarray, readings: np.ndarray, wheel_radius: float) -> np.ndarray:
    """Every sample's features (`FEATURE_NAMES` order) of one run sampled at a constant period.

    Parameters
    ----------
    t : numpy.ndarray
        Sample stamps (s), increasing at a constant period.
    readings : numpy.ndarray
        Rows of (stamp, axial velocity, wheel velocity, arm angle, embedment, preload).
    wheel_radius : float
        m, for the wheel's surface speed.

    Returns
    -------
    numpy.ndarray
        Floats of shape (n, len(FEATURE_NAMES)).

    """
    t = np.asarray(t, dtype=float)
    raw = channels(readings, wheel_radius)
    if t.size == 0:
        return np.zeros((0, len(FEATURE_NAMES)))
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    means = []
    for tau in (SHORT, LONG):
        a = _smoothing(dt, tau)
        # y[k] = y[k-1] + a (x[k] - y[k-1]) with y[0] = x[0], the online filter's recursion
        means.append(lfilter([a], [1.0, a - 1.0], raw, axis=0, zi=(1.0 - a) * raw[:1])[0] if a > 0.0 else raw.copy())
    short, long_ = means
    columns = (raw, short, long_, short - _lagged(t, short, SHORT_LAG), long_ - _lagged(t, long_, LONG_LAG))
    return np.stack(columns, axis=2).reshape(t.size, -1)


class OnlineFeatures:
    """`batch_features` one sample at a time: `update(stamp, row)` with row as in `channels`."""

    def __init__(self, wheel_radius: float):
        self.wheel_radius = wheel_radius
        self._last: float | None = None
        self._short = self._long = None
        self._history = {SHORT_LAG: deque(), LONG_LAG: deque()}

    def _reference(self, lag: float, stamp: float, value: np.ndarray) -> np.ndarray:
        history = self._history[lag]
        history.append((stamp, value))
        at = stamp - lag
        # keep the last entry no later than stamp - lag (or the run's first sample) at the front
        while len(history) > 2 and history[1][0] <= at + _STAMP_TOLERANCE:
            history.popleft()
        (t0, v0), (t1, v1) = history[0], history[1] if len(history) > 1 else history[0]
        w = min(max((at - t0) / (t1 - t0), 0.0), 1.0) if t1 > t0 else 0.0
        return v0 + w * (v1 - v0)

    def update(self, stamp: float, reading: tuple[float, ...]) -> np.ndarray:
        """The features of one reading (stamp, axial velocity, wheel velocity, arm angle, embedment, preload)."""
        raw = channels(reading, self.wheel_radius)[0]
        dt = 0.0 if self._last is None else stamp - self._last
        self._last = stamp
        if self._short is None:
            self._short, self._long = raw.copy(), raw.copy()
        else:
            self._short = self._short + _smoothing(dt, SHORT) * (raw - self._short)
            self._long = self._long + _smoothing(dt, LONG) * (raw - self._long)
        short_change = self._short - self._reference(SHORT_LAG, stamp, self._short)
        long_change = self._long - self._reference(LONG_LAG, stamp, self._long)
        return np.stack((raw, self._short, self._long, short_change, long_change), axis=1).reshape(-1)


@dataclass
class Fitted:
    """A fitted classifier and how it was chosen."""

    model: object
    params: dict
    cv: list[dict]
    """Mean and spread of the fold accuracies of every grid point."""
    rows: int
    groups: list[str]
    fit_time_s: float


def fit(features: np.ndarray, labels: np.ndarray, groups: np.ndarray) -> Fitted:
    """Choose `GRID`'s hyperparameters by GroupKFold over `groups` (one group a training run), refit.

    Parameters
    ----------
    features : numpy.ndarray
        (n, len(FEATURE_NAMES)) training rows.
    labels : numpy.ndarray
        The truth's regime index of each row.
    groups : numpy.ndarray
        The training run (its key) of each row; no run is split across folds.

    Returns
    -------
    Fitted
        The refitted classifier and its cross-validation.

    """
    import time

    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.model_selection import GridSearchCV, GroupKFold
    from threadpoolctl import threadpool_limits

    started = time.perf_counter()
    search = GridSearchCV(HistGradientBoostingClassifier(**FIXED), {k: list(v) for k, v in GRID.items()},
                          cv=GroupKFold(n_splits=FOLDS), scoring='accuracy', refit=True)
    with threadpool_limits(1):  # one thread a fit: OpenMP's threads on a shared machine cost up to 6x
        search.fit(features, labels, groups=groups)
    cv = [{'params': {k: (float(v) if isinstance(v, float) else int(v)) for k, v in params.items()},
           'accuracy_mean': float(mean), 'accuracy_std': float(std)}
          for params, mean, std in zip(search.cv_results_['params'], search.cv_results_['mean_test_score'],
                                       search.cv_results_['std_test_score'])]
    return Fitted(search.best_estimator_, {**cv[int(search.best_index_)]['params'], **FIXED}, cv,
                  int(labels.size), sorted(set(groups.tolist())), time.perf_counter() - started)


def predict(model, features: np.ndarray) -> np.ndarray:
    """Regime indices of a whole run's rows (one call)."""
    return np.asarray(model.predict(features), dtype=int) if len(features) else np.zeros(0, dtype=int)


class LearnedDetector:
    """The streaming form: `update(stamp, reading)` -> regime index, one sample at a time."""

    def __init__(self, model, wheel_radius: float):
        self.model = model
        self.features = OnlineFeatures(wheel_radius)

    def update(self, stamp: float, reading: tuple[float, ...]) -> int:
        row = self.features.update(stamp, reading)
        return int(self.model.predict(row[None, :])[0])
