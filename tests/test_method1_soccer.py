"""Method 1 on the soccer (paper) scene: the lost-code actions it learns from one-action runs,
and Fig. 6a's signature (stage 1 is a single forward ellipsoid)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.numpy_step import PWS8
from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.scenes import make_scene

SCENE = make_scene("paper")
PARAMS = SCENE.default_params()
NAMES = SCENE.primitive_names


def test_lost_choice_takes_each_codes_best_rate_and_the_best_overall_where_none_won():
    # codes 0..2, primitives 0..2: code 0 -> primitive 2 (2 of 2 beat 3 of 4), code 1 -> 0,
    # code 2 never won -> the best overall rate (primitive 0: 4 of 5 ... vs 2: 2 of 3)
    code = jnp.array([0, 0, 0, 0, 0, 0, 1, 1, 2, 2, 2])
    prims = jnp.array([1, 1, 1, 1, 2, 2, 0, 0, 0, 1, 2])
    won = jnp.array([1, 1, 1, 0, 1, 1, 1, 1, 0, 0, 0], bool)
    tried = jnp.ones(11, bool).at[3].set(True)
    actions, wins, tries = M.lost_choice(code, prims, tried, won, 3, 3)[:3]
    assert np.asarray(actions).tolist() == [2, 0, 0]
    assert np.asarray(wins).tolist() == [[0, 3, 2], [2, 0, 0], [0, 0, 0]]
    assert np.asarray(tries).tolist() == [[0, 4, 2], [2, 0, 0], [1, 1, 1]]
    # an untried run counts for nothing
    actions = M.lost_choice(code, prims, tried.at[4].set(False).at[5].set(False), won, 3, 3)[0]
    assert np.asarray(actions).tolist() == [1, 0, 0]


@pytest.mark.slow
def test_lost_codes_learn_to_turn_towards_the_side_they_were_lost_to():
    """One ellipsoid over all of the observed sensor space: a lost-view run succeeds when ball and
    goal are back in view within the action. With short (10-tick) actions, an object lost to the
    left is found by turning the heading left, one lost to the right by turning it right."""
    m = SCENE.obs_dim
    scale = np.asarray(SCENE.feature_scale, np.float32)
    cov = np.diag((10.0 * scale) ** 2).astype(np.float32)  # far wider than any observed vector
    ells = E.empty(1, m).replace(
        mean=jnp.zeros((1, m)),
        cov=jnp.asarray(cov)[None],
        whiten=jnp.asarray(np.linalg.inv(np.linalg.cholesky(cov)))[None],
        active=jnp.ones(1, bool),
        rank=jnp.ones(1, jnp.int32),
    )
    cfg = M.Method1Config(action_ticks=10, lost_rollouts=4096)
    actions, wins, tries = (
        np.asarray(a)
        for a in jax.jit(M.make_lost_actions(SCENE, PARAMS, cfg))(ells, jax.random.PRNGKey(0))[:3]
    )
    # code = ball digit + 3 * goal digit; digit 1: lost to the left (u < 0), 2: to the right.
    # A primitive turns the heading to the left (counterclockwise) when its right wheel is faster.
    assert PARAMS.primitive_set == "pws8"
    turn = np.sign(PWS8[:, 1] - PWS8[:, 0])
    left, right = [1, 3, 4], [2, 6, 8]
    for c in left + right:
        assert tries[c].sum() > 50 and wins[c].sum() > 0, (c, tries[c], wins[c])
        assert turn[int(actions[c])] == (1 if c in left else -1), (
            c,
            NAMES[int(actions[c])],
            wins[c] / np.maximum(tries[c], 1),
        )


@pytest.mark.slow
def test_fig6a_stage_one_is_a_single_forward_ellipsoid():
    """Under the default readings (x0.8 per tick) only driving forward scores often enough in one
    100-tick action to make a stage-1 state (docs/readings.md: Fig. 6a's signature)."""
    cfg = M.Method1Config(
        rollouts_per_stage=8192, max_stages=1, coverage_samples=1024, lost_rollouts=256
    )
    built = M.build(SCENE, PARAMS, cfg, jax.random.PRNGKey(0), progress=False)
    active = np.asarray(built.policy.ells.active)
    assert [NAMES[int(a)] for a in np.asarray(built.policy.actions)[active]] == ["forward"]
    points = np.asarray(built.build.stage_points)[0]
    assert points[NAMES.index("forward")] >= 5 * max(
        np.delete(points, NAMES.index("forward")).max(), 1
    )
    assert dataclasses.asdict(cfg)["action_ticks"] == 100
