"""The learning-curve measures (`sensorseg_jax.learning.curves`) on hand-made success sequences,
and the method 2 experiments' `--set` override parser."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.method2_common import parse_set
from sensorseg_jax.learning import curves
from sensorseg_jax.methods import method2 as m2
from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes.base import BALL_OUT, GOAL, TIMEOUT


def test_last20_and_its_rate_on_known_counts():
    s = [1] * 5 + [0] * 20  # five goals, then none
    count, rate = curves.last20(s), curves.last20_rate(s)
    assert count[[0, 4, 19, 20, 24]].tolist() == [1, 5, 5, 4, 0]  # trial 21 drops trial 1
    assert rate[0] == 1.0 and rate[9] == 0.5 and rate[19] == 0.25  # over the trials so far
    assert rate[20] == 0.2 and rate[24] == 0.0  # over 20 from trial 20 on


def test_headline_is_the_mean_of_success_last20_over_trials_1001_to_1110():
    s = np.zeros(1200, int)
    s[980:1110] = 1  # every last-20 window ending in trials 1001-1110 is all goals
    h = curves.headline(s)
    assert h == {"success_last20_mean": 1.0, "trials": [1001, 1110]}
    # the run's own last 110 trials (1091-1200) are another thing: 20 full windows, then 19 .. 1
    assert curves.last20_rate(s)[-110:].mean() == pytest.approx((20 + 190 / 20) / 110)
    # a run shorter than 1110 trials: its last 110 (the default 600: trials 491-600)
    s = np.zeros(600, int)
    s[::10] = 1  # one goal in ten: two in every 20 trials
    assert curves.headline(s) == {"success_last20_mean": pytest.approx(0.1), "trials": [491, 600]}
    # shorter than 110: every trial, the first ones over the trials so far
    assert curves.headline([1, 0, 0, 0]) == {
        "success_last20_mean": pytest.approx((1 + 1 / 2 + 1 / 3 + 1 / 4) / 4),
        "trials": [1, 4],
    }


def test_learning_ends_counts_each_end():
    ends = curves.learning_ends([GOAL, TIMEOUT, TIMEOUT, BALL_OUT])
    assert ends == {"goal": 1, "ball_out": 1, "robot_out": 0, "timeout": 2}


def test_parse_set_types_the_values_and_names_a_bad_key_or_value():
    cfg = parse_set(
        m2.Method2Config(),
        [
            "gamma=0.95",
            "max_action_ticks=30",
            "replan=false",
            "q_init=zero",
            "split.min_split_data=8",
        ],
    )
    assert cfg.gamma == 0.95 and cfg.max_action_ticks == 30 and cfg.replan is False
    assert cfg.q_init == "zero" and cfg.split.min_split_data == 8
    assert isinstance(cfg.max_action_ticks, int) and isinstance(cfg.split.min_split_data, int)
    with pytest.raises(ParamError, match=r"--set nosuch: Method2Config has no field 'nosuch'"):
        parse_set(m2.Method2Config(), ["nosuch=1"])
    with pytest.raises(ParamError, match=r"--set split.nope: SplitRule has no field 'nope'"):
        parse_set(m2.Method2Config(), ["split.nope=1"])
    with pytest.raises(ParamError, match=r"--set gamma='high': expected a number"):
        parse_set(m2.Method2Config(), ["gamma=high"])
    with pytest.raises(ParamError, match=r"--set max_action_ticks='2.5': expected an int"):
        parse_set(m2.Method2Config(), ["max_action_ticks=2.5"])
    with pytest.raises(ParamError, match=r"expected name=value"):
        parse_set(m2.Method2Config(), ["gamma"])
    with pytest.raises(ParamError, match=r"gamma=2.0 must be in"):  # the config's own range check
        parse_set(m2.Method2Config(), ["gamma=2"])
