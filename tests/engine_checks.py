"""Checks every physics engine of the soccer scene must pass (shared by its test files)."""

import numpy as np

from sensorseg_jax.learning.evaluation import evaluate, make_starts
from sensorseg_jax.learning.policy import RepeatPrimitive


def check_the_harness_runs(scene, num_trials: int, trial_ticks: int = 8) -> dict:
    """Evaluation starts are in view, and every trial of a repeated forward ends in one event."""
    params = scene.default_params()
    starts = make_starts(scene, params, num_trials, seed=0)
    assert np.all(np.asarray(starts.obs.visible))
    summary = evaluate(scene, params.replace(trial_ticks=trial_ticks), starts, RepeatPrimitive(0))
    assert summary["trials"] == num_trials
    assert sum(summary["failures"].values()) + summary["successes"] == num_trials
    return summary
