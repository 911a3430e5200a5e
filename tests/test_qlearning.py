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
from sensorseg_jax.scenes import GOAL, RUNNING, TIMEOUT, make_scene
from sensorseg_jax.sensing.obs import Obs


def test_single_transition_is_eq1():
    q = jnp.array([[0.0, 0.5], [1.0, 2.0]])
    new = QL.q_update(
        q,
        jnp.array([0]),
        jnp.array([1]),
        jnp.array([0.3]),
        jnp.array([1]),
        jnp.array([False]),
        jnp.array([True]),
        alpha=0.25,
        gamma=0.9,
    )
    expected = (1 - 0.25) * 0.5 + 0.25 * (0.3 + 0.9 * 2.0)
    assert float(new[0, 1]) == pytest.approx(expected)
    np.testing.assert_array_equal(
        np.asarray(new)[[0, 1, 1], [0, 0, 1]], np.asarray(q)[[0, 1, 1], [0, 0, 1]]
    )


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
    cfg = QL.QConfig(
        num_envs=256,
        chunk_ticks=50,
        pool_size=512,
        budget_ticks=256 * 50 * 40,
        eval_every_ticks=256 * 50 * 10,
        val_trials=200,
        gamma=0.9,
        epsilon=0.2,
    )
    starts = ev.make_starts(scene, params, 500, seed=1)
    validate = lambda pol: ev.evaluate(scene, params, starts, pol)["success_rate"]  # noqa: E731
    q, log = QL.train(
        scene,
        params,
        bin_state,
        25,
        lambda q: BinQPolicy(q=q),
        cfg,
        jax.random.PRNGKey(0),
        validate,
        progress=False,
    )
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
    cfg = QL.QConfig(
        num_envs=64,
        chunk_ticks=10,
        pool_size=128,
        budget_ticks=64 * 10 * 2,
        eval_every_ticks=64 * 10,
        val_trials=50,
        easy_ticks=64 * 10,
    )
    starts = ev.make_starts(scene, params, 50, seed=1)
    validate = lambda pol: ev.evaluate(scene, params, starts, pol)["success_rate"]  # noqa: E731
    with pytest.raises(ParamError, match="easiness"):
        QL.train(
            scene,
            params,
            bin_state,
            25,
            lambda q: BinQPolicy(q=q),
            cfg,
            jax.random.PRNGKey(0),
            validate,
            progress=False,
        )
    near = lambda o: -jnp.sum((o.x - 10.0) ** 2)  # noqa: E731
    init, chunk = QL.make_chunk(scene, params, bin_state, 25, cfg, easiness=near)
    carry = chunk(init(jax.random.PRNGKey(0)), 0.05)
    # with only the easiest 5 % of starts, restarted trials begin next to the goal
    restarted = np.asarray(carry.states.t) < cfg.chunk_ticks
    dist = np.linalg.norm(np.asarray(carry.states.world)[restarted] - 10.0, axis=1)
    assert restarted.any() and np.median(dist) < 6.0
    q, log = QL.train(
        scene,
        params,
        bin_state,
        25,
        lambda q: BinQPolicy(q=q),
        cfg,
        jax.random.PRNGKey(0),
        validate,
        progress=False,
        easiness=near,
    )
    assert log["search_ticks"] == cfg.budget_ticks


def _reference_chunk(scene, params, classify, config, c: QL.QCarry) -> QL.QCarry:
    """The chunk written the plain way: an env whose trial ends restarts in the same tick."""
    key, k_pool, k_ticks = jax.random.split(c.key, 3)
    pool = scene.reset_batch(k_pool, params, config.pool_size)
    pool_s = jax.vmap(classify)(pool.obs)

    def tick(c, k):
        k_pick, k_act = jax.random.split(k)
        states = scene.step_batch(c.states, c.primitive, params)
        held = c.held + 1
        s_next = jax.vmap(classify)(states.obs)
        done = states.event != RUNNING
        ended = done | (s_next != c.state) | (held >= config.max_action_ticks)
        reward = (states.event == GOAL).astype(jnp.float32)
        q = QL.q_update(
            c.q,
            c.state,
            c.primitive,
            reward,
            s_next,
            done & (states.event != TIMEOUT),
            ended,
            config.alpha,
            config.gamma,
        )
        pick = jax.random.randint(k_pick, done.shape, 0, config.pool_size)
        states = jax.tree.map(
            lambda p, s: jnp.where(done.reshape(done.shape + (1,) * (s.ndim - 1)), p[pick], s),
            pool,
            states,
        )
        s_now = jnp.where(done, pool_s[pick], s_next)
        prim = QL.epsilon_greedy(k_act, q, s_now, config.epsilon)
        return c.replace(
            states=states,
            state=jnp.where(ended, s_now, c.state),
            primitive=jnp.where(ended, prim, c.primitive),
            held=jnp.where(ended, 0, held),
            q=q,
        ), None

    c, _ = jax.lax.scan(tick, c, jax.random.split(k_ticks, config.chunk_ticks))
    return c.replace(key=key)


def test_deferred_restarts_match_restarting_in_the_same_tick():
    """make_chunk restarts finished trials at the next tick's start (for speed); the learning is
    the same as restarting at once: same Q, states and actions."""
    scene = make_scene("paper")
    params = scene.default_params().replace(trial_ticks=12)  # many restarts in a short chunk
    th = G.GridThresholds.thirds()
    classify = lambda o: G.grid_state(th, o)  # noqa: E731
    cfg = QL.QConfig(num_envs=64, chunk_ticks=30, pool_size=128, epsilon=0.3)
    init, chunk = QL.make_chunk(scene, params, classify, G.NUM_STATES, cfg)
    c0 = jax.jit(init)(jax.random.PRNGKey(3))
    fast = jax.jit(chunk)(c0)
    ref = jax.jit(lambda c: _reference_chunk(scene, params, classify, cfg, c))(c0)
    assert bool(
        jnp.all(ref.states.t < cfg.chunk_ticks)
    )  # every trial restarted (time-outs at 12, 24)
    assert bool(jnp.all(fast.states.event == RUNNING))  # none left pending at the chunk's end
    for name in ("state", "primitive", "held"):
        np.testing.assert_array_equal(
            np.asarray(getattr(fast, name)), np.asarray(getattr(ref, name)), err_msg=name
        )
    np.testing.assert_allclose(np.asarray(fast.q), np.asarray(ref.q), atol=1e-6)
    for a, b in zip(jax.tree.leaves(fast.states), jax.tree.leaves(ref.states)):
        np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), atol=1e-3)
