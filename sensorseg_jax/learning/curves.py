"""Learning curves of a run of trials: the paper's success in the last 20 trials (Fig. 13), and the
one measure of "the last 110 trials" that every method 2 experiment reports (`headline`)."""

from __future__ import annotations

import numpy as np

from sensorseg_jax.scenes.base import BALL_OUT, EVENT_NAMES, GOAL, ROBOT_OUT, TIMEOUT


def last20(success) -> np.ndarray:
    """Successes among the last 20 trials (fewer at the start), per trial: the paper's Fig. 13."""
    c = np.concatenate([[0], np.cumsum(np.asarray(success, np.int64))])
    i = np.arange(1, len(success) + 1)
    return c[i] - c[np.maximum(i - 20, 0)]


def last20_rate(success) -> np.ndarray:
    """The paper's success rate of Fig. 13 per trial: successes in the last 20 trials / 20
    (over the trials so far, while fewer than 20)."""
    n = np.minimum(np.arange(1, len(success) + 1), 20)
    return last20(success) / n


HEADLINE_WINDOW = (1000, 1110)  # trials whose success_last20 the headline averages (Fig. 13's end)


def headline_trials(num_trials: int, window=HEADLINE_WINDOW) -> tuple[int, int]:
    """The 0-based slice [lo, hi) of trials the headline averages: the window's trials (lo, hi],
    or a run's last hi - lo trials (all of them when fewer) when it ends before the window does."""
    lo, hi = window
    if hi > num_trials:
        lo, hi = max(num_trials - (hi - lo), 0), num_trials
    return lo, hi


def headline(success, window=HEADLINE_WINDOW) -> dict:
    """The one measure of "the last 110 trials": the mean of success_last20 (`last20_rate`) over
    trials 1001-1110, or over the run's last 110 trials when it is shorter than 1110 trials.
    `trials`: the first and last trial (1-based) averaged."""
    lo, hi = headline_trials(len(success), window)
    rate = last20_rate(success)
    return {
        "success_last20_mean": float(rate[lo:hi].mean()) if hi > lo else None,
        "trials": [lo + 1, hi],
    }


def learning_ends(events) -> dict:
    """How the given learning trials ended: counts of goal, ball out, robot out and time-out."""
    events = np.asarray(events)
    return {EVENT_NAMES[e]: int((events == e).sum()) for e in (GOAL, BALL_OUT, ROBOT_OUT, TIMEOUT)}


__all__ = [
    "HEADLINE_WINDOW",
    "headline",
    "headline_trials",
    "last20",
    "last20_rate",
    "learning_ends",
]
