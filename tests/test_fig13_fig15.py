"""Fig. 15's change of world and its recovery measure; Fig. 13's diagnosis of timed-out trials
(the cycle detector behind the README's loop claims). Hand-made inputs, small budgets."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import fig13_incremental as f13
from experiments import fig15_env_change as f15
from sensorseg_jax.methods import method2 as m2
from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes import make_scene
from sensorseg_jax.scenes.base import GOAL, TIMEOUT

# --- Fig. 15: the world changes at change_trial ----------------------------------------------------


class _Stop(Exception):
    pass


def test_fig15_doubles_the_ball_and_nothing_else_from_change_trial(monkeypatch, tmp_path):
    got = {}

    def make_trainer(cfg, scene, params, params_after=None, change_trial=None):
        got.update(params=params, after=params_after, change_trial=change_trial)
        raise _Stop

    monkeypatch.setattr(m2, "make_trainer", make_trainer)
    with pytest.raises(_Stop):
        f15.main(["--smoke", "--out", str(tmp_path), "--change-trial", "7", "--trials", "30"])
    params, after = got["params"], got["after"]
    assert got["change_trial"] == 7
    assert float(after.ball_diameter) == pytest.approx(2 * float(params.ball_diameter))
    assert after.replace(ball_diameter=params.ball_diameter) == params


@pytest.mark.slow  # compiles a method 2 trainer (~30 s); the wiring test above runs by default
def test_the_trainer_switches_to_params_after_at_change_trial():
    """Trials 0 .. change_trial - 1 run in `params`, the rest in `params_after` (here: a one-tick
    time limit, so every trial from the change on is a one-tick time-out)."""
    cfg = m2.Method2Config(
        num_trials=6, data_capacity=128, region_capacity=6, max_splits=2, max_action_ticks=20
    )
    scene = make_scene("paper")
    params = scene.default_params().replace(trial_ticks=60)
    _, metrics = jax.jit(
        m2.make_train(
            cfg, scene, params, params_after=params.replace(trial_ticks=1), change_trial=3
        )
    )(jax.random.PRNGKey(0))
    ticks, event = np.asarray(metrics.ticks), np.asarray(metrics.event)
    assert np.all(ticks[3:] == 1) and np.all(event[3:] == TIMEOUT), (ticks, event)
    assert np.all(ticks[:3] > 1), ticks
    with pytest.raises(ParamError, match="give both params_after and change_trial"):
        m2.make_trainer(cfg, scene, params, params_after=params)


def test_recovery_on_hand_made_success_sequences():
    # a perfect learner drops to 0 at the change and is back after 8 trials (windows of 4)
    s = [1] * 8 + [0, 0, 0, 0, 1, 1, 1, 1, 1, 1]
    r = f15.recovery(s, change_trial=8, window=4)
    assert (
        r["rate_before"] == 1.0
        and r["rate_first_window_after"] == 0.0
        and r["rate_min_after"] == 0.0
    )
    assert r["trials_to_min"] == 4 and r["dropped"]
    assert r["recovered_after_trials"] == 8 and r["recovered_within_noise_after_trials"] == 8
    assert r["recovered_80_after_trials"] == 8 and r["recovered_80_at_trial"] == 16
    assert r["block_rates_after"] == [0.0, 1.0] and r["rate_last_window"] == 1.0
    # back to 3 in 4 only: not recovered, but above a 70 % floor from the window ending 7 trials in
    s = [1] * 8 + [0, 0, 0, 0, 1, 1, 1, 0, 1, 1, 1, 0]
    r = f15.recovery(s, change_trial=8, window=4, share=0.7)
    assert r["recovered_after_trials"] is None and r["recovered_within_noise_after_trials"] is None
    assert (
        r["recovered_80_after_trials"] == 7
        and r["recovered_80_at_trial"] == 15
        and r["share"] == 0.7
    )
    # a learner the change does not touch: no drop beyond two standard errors of the rate before
    s = [1, 0] * 4 + [0, 1] * 4
    r = f15.recovery(s, change_trial=8, window=4)
    assert r["rate_before"] == 0.5 and not r["dropped"] and r["recovered_after_trials"] == 4


# --- Fig. 13: timed-out trials read as cycles of (state, action) -----------------------------------


def _traces():
    """Four trials of 24 ticks: a period-2 loop, a period-1 loop, a wander (all time-outs), a goal.
    The diagnosis reads the second half (ticks 12 .. 23) of each time-out."""
    N, T, R = 4, 24, 4
    state = np.zeros((N, T), np.int32)
    action = np.zeros((N, T), np.int32)
    new = np.zeros((N, T), bool)
    visible = np.ones((N, T, 2), bool)
    prim = np.zeros((N, T), np.int32)
    event = np.zeros((N, T), np.int32)
    event[:3, -1] = TIMEOUT
    event[3, -1] = GOAL
    # trial 0: s1 -(to state 2)-> s2 -(forward)-> s1 ..., a new action every 2 ticks
    state[0] = np.where(np.arange(T) // 2 % 2 == 0, 1, 2)
    action[0] = np.where(state[0] == 1, 2, R)
    new[0, ::2] = True
    # trial 1: s3 and "back" again and again (the cap ends it), every 4 ticks; the ball seen half the time
    state[1], action[1], prim[1] = 3, R + 1, 1
    new[1, ::4] = True
    visible[1, 12::2, 0] = False
    # trial 2: a new state on every tick; its last six actions repeat once only (three repeats make a cycle)
    state[2] = np.arange(T)
    state[2, 12:] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 6, 7, 8]
    action[2] = R
    new[2] = True
    return state, action, new, visible, prim, event


def test_timeout_diagnosis_finds_the_cycles(monkeypatch):
    monkeypatch.setattr(f13, "make_starts", lambda *a: None)
    monkeypatch.setattr(f13, "trace_policy", lambda *a: _traces())
    scene = SimpleNamespace(primitive_names=("forward", "back"))
    policy = SimpleNamespace(target_ok=jnp.zeros(4, bool), num_primitives=2)
    d = f13.timeout_diagnosis(scene, None, policy, 4, 0)
    assert d["trials"] == 4 and d["timeouts"] == 3
    assert d["period_counts"] == {"1": 1, "2": 1, "wander": 1}
    assert d["cycle_share"] == pytest.approx(2 / 3)
    assert dict(d["commonest_cycles"]) == {"s1:to state 2 -> s2:forward": 1, "s3:back": 1}
    assert d["ticks_per_action_in_cycles"] == pytest.approx((12 / 6 + 12 / 3) / 2)
    assert d["share_of_cycle_ticks_with_ball_and_goal_in_view"] == pytest.approx((1.0 + 0.5) / 2)
    assert d["mean_states_in_second_half"] == pytest.approx((2 + 1 + 9) / 3)
    assert f13.timeout_diagnosis(scene, None, policy, 0, 0) is None
