"""Batched Q-learning (Eq. 1) and the hand-designed grid of the previous work."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.learning import qlearning as QL
from sensorseg_jax.learning.policy import Policy
from sensorseg_jax.methods import grid as G
from sensorseg_jax.params import GridParams, ParamError
from sensorseg_jax.pytree import pytree_dataclass
from sensorseg_jax.scenes import make_scene
from sensorseg_jax.sensing.obs import Obs


def test_single_transition_is_eq1():
    q = jnp.array([[0.0, 0.5], [1.0, 2.0]])
    new = QL.q_update(q, jnp.array([0]), jnp.array([1]), jnp.array([0.3]), jnp.array([1]),
                      jnp.array([False]), jnp.array([True]), alpha=0.25, gamma=0.9)
    expected = (1 - 0.25) * 0.5 + 0.25 * (0.3 + 0.9 * 2.0)
    assert float(new[0, 1]) == pytest.approx(expected)
    np.testing.assert_array_equal(np.asarray(new)[[0, 1, 1], [0, 0, 1]], np.asarray(q)[[0, 1, 1], [0, 0, 1]])


def test_batched_update_averages_targets_and_respects_terminal_and_mask():
    q = jnp.zeros((3, 2)).at[2].set(jnp.array([4.0, 1.0]))
    s = jnp.array([0, 0, 1, 1])
    a = jnp.array([1, 1, 0, 0])
    r = jnp.array([1.0, 0.0, 1.0, 5.0])
    nxt = jnp.array([2, 2, 2, 2])
    terminal = jnp.array([False, True, True, True])
    mask = jnp.array([True, True, True, False])
    new = QL.q_update(q, s, a, r, nxt, terminal, mask, alpha=0.5, gamma=0.5)
    # (0, 1): targets 1 + 0.5 * 4 = 3 and 0 (terminal) -> mean 1.5 -> 0 + 0.5 * 1.5
    assert float(new[0, 1]) == pytest.approx(0.75)
    # (1, 0): only the unmasked terminal transition, target 1 -> 0.5
    assert float(new[1, 0]) == pytest.approx(0.5)
    assert float(new[2, 0]) == 4.0


def test_grid_has_243_observed_states_and_lost_cells():
    th = G.GridThresholds.thirds()
    rng = np.random.default_rng(0)
    lows, highs = np.array([0, -270, 0, -256, -1.0]), np.array([270, 270, 480, 256, 1.0])
    x = jnp.asarray(rng.uniform(lows, highs, size=(20000, 5)), jnp.float32)
    vis = jnp.ones((20000, 2), bool)
    side = jnp.ones((20000, 2), jnp.int32)
    states = np.asarray(jax.vmap(lambda xx: G.grid_state(th, Obs(xx, vis[0], side[0])))(x))
    assert set(np.unique(states)) == set(G.observed_states().tolist())
    assert len(G.observed_states()) == G.NUM_OBSERVED_STATES == 243
    lost = Obs(x=jnp.zeros(5), visible=jnp.array([False, True]), side=jnp.array([-1, 1]))
    lost_r = Obs(x=jnp.zeros(5), visible=jnp.array([False, True]), side=jnp.array([1, 1]))
    s_l, s_r = int(G.grid_state(th, lost)), int(G.grid_state(th, lost_r))
    assert s_l != s_r and s_l // G.GOAL_CELLS == 9 and s_r // G.GOAL_CELLS == 10
    assert s_l not in G.observed_states()


@pytree_dataclass
class BinQPolicy(Policy):
    q: jnp.ndarray

    def act(self, carry, obs, key):
        return jnp.argmax(self.q[bin_state(obs)]).astype(jnp.int32), carry


def bin_state(obs):
    cell = jnp.clip((obs.x // 4).astype(jnp.int32), 0, 4)
    return cell[0] * 5 + cell[1]


def test_q_learning_learns_to_reach_the_goal_in_a_small_world():
    scene = make_scene("gridworld")
    params = GridParams(size=20.0, goal_radius=3.0, trial_ticks=100)
    cfg = QL.QConfig(num_envs=256, chunk_ticks=50, pool_size=512, budget_ticks=256 * 50 * 40,
                     eval_every_ticks=256 * 50 * 10, val_trials=200, gamma=0.9, epsilon=0.2)
    starts = ev.make_starts(scene, params, 500, seed=1)
    validate = lambda pol: ev.evaluate(scene, params, starts, pol)["success_rate"]  # noqa: E731
    q, log = QL.train(scene, params, bin_state, 25, lambda q: BinQPolicy(q=q), cfg, jax.random.PRNGKey(0),
                      validate, progress=False)
    untrained = validate(BinQPolicy(q=jnp.zeros((25, 4))))
    trained = validate(BinQPolicy(q=q))
    assert trained > 0.9 > untrained + 0.3, (trained, untrained)
    assert log["search_ticks"] % (256 * 50) == 0 and log["learning_curve"]


def test_config_errors_name_the_field():
    with pytest.raises(ParamError, match="num_envs"):
        QL.QConfig(num_envs=0).validate()
    with pytest.raises(ParamError, match="epsilon"):
        QL.QConfig(epsilon=1.5).validate()


def test_easy_missions_need_an_easiness_and_rank_near_starts_first():
    scene = make_scene("gridworld")
    params = GridParams(size=20.0, goal_radius=3.0, trial_ticks=50)
    cfg = QL.QConfig(num_envs=64, chunk_ticks=10, pool_size=128, budget_ticks=64 * 10 * 2,
                     eval_every_ticks=64 * 10, val_trials=50, easy_ticks=64 * 10)
    starts = ev.make_starts(scene, params, 50, seed=1)
    validate = lambda pol: ev.evaluate(scene, params, starts, pol)["success_rate"]  # noqa: E731
    with pytest.raises(ParamError, match="easiness"):
        QL.train(scene, params, bin_state, 25, lambda q: BinQPolicy(q=q), cfg, jax.random.PRNGKey(0), validate,
                 progress=False)
    near = lambda o: -jnp.sum((o.x - 10.0) ** 2)  # noqa: E731
    init, chunk = QL.make_chunk(scene, params, bin_state, 25, cfg, easiness=near)
    carry = chunk(init(jax.random.PRNGKey(0)), 0.05)
    # with only the easiest 5 % of starts, restarted trials begin next to the goal
    restarted = np.asarray(carry.states.t) < cfg.chunk_ticks
    dist = np.linalg.norm(np.asarray(carry.states.world)[restarted] - 10.0, axis=1)
    assert restarted.any() and np.median(dist) < 6.0
    q, log = QL.train(scene, params, bin_state, 25, lambda q: BinQPolicy(q=q), cfg, jax.random.PRNGKey(0),
                      validate, progress=False, easiness=near)
    assert log["search_ticks"] == cfg.budget_ticks
