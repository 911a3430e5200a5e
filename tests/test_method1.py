"""Method 1 on the toy world (Simulation I): stage structure, determinism, policy."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.params import GridParams, ParamError
from sensorseg_jax.scenes import make_scene

SCENE = make_scene("gridworld")
PARAMS = GridParams()
# The toy world re-decides on every state change (its best rule: see the policy test below).
CFG = M.Method1Config(action_ticks=100, rollouts_per_stage=8192, coverage_samples=4096, max_stages=4,
                      lost_rollouts=16, switch_on="state_change")


@pytest.fixture(scope="module")
def built():
    return M.build(SCENE, PARAMS, CFG, jax.random.PRNGKey(0), progress=False)


def stage_states(result, stage):
    ells = result.policy.ells
    keep = np.asarray(ells.active) & (np.asarray(ells.rank) == stage)
    return [(SCENE.primitive_names[int(a)], np.asarray(ells.mean[j]))
            for j, a in zip(np.flatnonzero(keep), np.asarray(result.policy.actions)[keep])]


def test_stage_one_states_lie_on_the_side_their_action_points_from(built):
    centre = PARAMS.size / 2
    states = stage_states(built, 1)
    assert sorted(a for a, _ in states) == ["down", "left", "right", "up"]
    for action, (x, y) in states:
        side = {"up": centre - y, "down": y - centre, "right": centre - x, "left": x - centre}[action]
        across = abs(x - centre) if action in ("up", "down") else abs(y - centre)
        assert side > 2 * PARAMS.goal_radius, (action, x, y)   # moving `action` heads to the goal
        assert across < PARAMS.goal_radius                     # in the goal's band


def test_later_stages_lead_to_earlier_ones(built):
    trans = np.asarray(built.build.transitions)
    rank = np.asarray(built.policy.ells.rank)
    active = np.asarray(built.policy.ells.active)
    slots = active.size
    for j in np.flatnonzero(active):
        dest = np.flatnonzero(trans[j])
        assert dest.size > 0
        for d in dest:
            assert d == slots or rank[d] < rank[j]  # the goal, or a state built earlier
    summary = M.summary(SCENE, CFG, built)
    assert summary["num_states"] == sum(summary["states_per_stage"]) == int(active.sum())
    assert summary["search_ticks"] == int(np.asarray(built.build.stage_ticks).sum()) + int(built.lost_ticks)
    assert np.all(np.diff(summary["coverage_per_stage"]) > 0)


def test_same_seed_gives_identical_states_and_another_seed_does_not(built):
    again = M.build(SCENE, PARAMS, CFG, jax.random.PRNGKey(0), progress=False)
    for a, b in zip(jax.tree.leaves(built), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = M.build(SCENE, PARAMS, CFG, jax.random.PRNGKey(1), progress=False)
    assert not np.array_equal(np.asarray(other.policy.ells.mean), np.asarray(built.policy.ells.mean))


def test_jitted_scan_build_vmaps_over_seeds_and_matches_the_driver(built):
    build_fn = jax.jit(jax.vmap(M.make_build(SCENE, PARAMS, CFG)))
    both = build_fn(jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)]))
    first = jax.tree.map(lambda x: x[0], both)
    np.testing.assert_array_equal(np.asarray(first.policy.ells.active), np.asarray(built.policy.ells.active))
    np.testing.assert_allclose(np.asarray(first.policy.ells.mean), np.asarray(built.policy.ells.mean), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(first.build.stage_ticks), np.asarray(built.build.stage_ticks))


@pytest.mark.parametrize("switch_on, floor", [("state_change", 0.95), ("lower_or_leave", 0.95), ("lower_stage", 0.75)])
def test_the_policy_reaches_the_goal_from_almost_everywhere(built, switch_on, floor):
    """Re-deciding when x leaves its state reaches the goal from almost everywhere in the toy
    world; `lower_stage` alone (the soccer default) keeps an action past an over-covering
    stage-1 ellipsoid until the interval expires, and times out from about a fifth of starts."""
    starts = ev.make_starts(SCENE, PARAMS, 1000, seed=3)
    result = ev.evaluate(SCENE, PARAMS, starts, built.policy.replace(switch_on=switch_on))
    assert result["success_rate"] > floor, result
    if floor < 0.95:
        return
    # a straight run is the shortest possible path; the policy is at most ~2x worse on average
    assert result["mean_ticks_to_goal"] < 2 * 50


def test_fixed_length_actions_decide_every_tick(built):
    pol = dataclasses.replace(built.policy, action_ticks=jnp.int32(1))
    obs = SCENE.state_at([50.0, 20.0], PARAMS).obs
    carry = pol.init(obs)
    _, carry = pol.act(carry, obs, None)
    assert int(carry.ticks) == 1 and bool(carry.ticks >= pol.action_ticks)  # expired: decides next tick


def test_config_errors_name_the_field():
    with pytest.raises(ParamError, match="rollouts_per_stage"):
        M.Method1Config(rollouts_per_stage=0).validate()
    with pytest.raises(ParamError, match="action_ticks"):
        M.Method1Config(action_ticks=0).validate()
    with pytest.raises(ParamError, match="coverage_threshold"):
        M.Method1Config(coverage_threshold=1.5).validate()


def test_one_tick_states_from_transitions_hug_the_goal():
    cfg = M.Method1Config(action_ticks=1, explore_envs=2048, explore_ticks=100, max_stages=3,
                          coverage_samples=2048, lost_rollouts=16, min_points=10)
    result = M.build(SCENE, PARAMS, cfg, jax.random.PRNGKey(0), progress=False)
    centre, r = PARAMS.size / 2, PARAMS.goal_radius
    stage1 = dict(stage_states(result, 1))
    assert set(stage1) == {"up", "down", "left", "right"}
    # one unit move from the goal circle: the state sits within about one step of its edge
    assert centre - r - 1.5 < stage1["up"][1] < centre - r + 0.5
    assert centre + r - 0.5 < stage1["down"][1] < centre + r + 1.5
    summary = M.summary(SCENE, cfg, result)
    assert summary["explore_ticks"] > 0 and summary["search_ticks"] >= summary["explore_ticks"]
    with pytest.raises(ParamError, match="action_ticks"):
        M.Method1Config(explore_envs=16, action_ticks=5).validate()


# ---- offline construction from a motion log (the paper's real-robot method 1) ----

def hand_log():
    """Four runs of five ticks (see the expected arrivals in the test)."""
    T, F = True, False
    running = [[T, T, T, T, T], [T, T, T, F, F], [T, T, F, F, F], [T, T, T, T, T]]
    observed = [[T, T, T, T, T], [T, F, T, T, T], [T, T, T, T, T], [T, T, F, T, T]]
    scored = [[F] * 5, [F, F, F, T, F], [F] * 5, [F] * 5]
    owner = [[-1, -1, 3, -1, -1], [-1] * 5, [-1, -1, -1, 5, -1], [-1, -1, 4, -1, 7]]
    log = M.MotionLog(x=jnp.zeros((4, 5, 2)), observed=jnp.array(observed), running=jnp.array(running),
                      scored=jnp.array(scored), code=jnp.zeros((4, 5), jnp.int32), prim=jnp.zeros(4, jnp.int32))
    return log, jnp.array(owner, jnp.int32)


def test_first_arrival_counts_ticks_to_the_first_state_or_goal_within_the_run():
    log, owner = hand_log()
    dist, dest = map(np.asarray, M.first_arrival(log, owner))
    far = M.FAR
    # run 0: the state at tick 2 is reached from ticks 0 and 1; nothing after it
    np.testing.assert_array_equal(dist[0], [2, 1, far, far, far])
    np.testing.assert_array_equal(dest[0, :2], [3, 3])
    # run 1: scores at tick 3 (-1 = the goal); tick 1 is out of view but the run goes on
    np.testing.assert_array_equal(dist[1], [3, 2, 1, far, far])
    np.testing.assert_array_equal(dest[1, :3], [-1, -1, -1])
    # run 2: the run ends (ball or robot out) at tick 2 before the state at tick 3
    np.testing.assert_array_equal(dist[2], [far] * 5)
    # run 3: a state seen with the view lost (tick 2) is no arrival; the first real one is at tick 4
    np.testing.assert_array_equal(dist[3], [4, 3, 2, 1, far])
    np.testing.assert_array_equal(dest[3, :4], [7, 7, 7, 7])


def test_record_vectors_keeps_the_fewest_whole_runs_that_reach_the_count():
    log = M.record_vectors(SCENE, PARAMS, jax.random.PRNGKey(0), 3000, 50, chunk=16)
    per_run = np.asarray(log.running).sum(1)
    assert per_run.sum() >= 3000 > per_run[:-1].sum()
    assert int(log.num_vectors) == per_run.sum() and int(log.ticks) == np.asarray(log.running)[:, :-1].sum()
    assert np.all(np.asarray(log.running)[:, 0])  # every run starts from a live reset
    with pytest.raises(ParamError, match="num_vectors"):
        M.record_vectors(SCENE, PARAMS, jax.random.PRNGKey(0), 0, 50)


@pytest.fixture(scope="module")
def log_built():
    cfg = dataclasses.replace(CFG, max_stages=4)
    log = M.record_vectors(SCENE, PARAMS, jax.random.PRNGKey(0), 20000, cfg.action_ticks)
    return cfg, log, M.build_from_log(SCENE, cfg, log, progress=False)


def test_states_from_a_log_of_20000_vectors_point_at_the_goal_and_chain(log_built):
    cfg, log, result = log_built
    centre = PARAMS.size / 2
    for action, (x, y) in stage_states(result, 1):  # moving `action` from the mean heads to the goal
        side = {"up": centre - y, "down": y - centre, "right": centre - x, "left": x - centre}[action]
        assert side > PARAMS.goal_radius, (action, x, y)
    trans, rank = np.asarray(result.build.transitions), np.asarray(result.policy.ells.rank)
    active = np.asarray(result.policy.ells.active)
    assert active.sum() >= 4
    for j in np.flatnonzero(active):
        dest = np.flatnonzero(trans[j])
        assert dest.size > 0 and all(d == active.size or rank[d] < rank[j] for d in dest)
    summary = M.summary(SCENE, cfg, result)
    assert summary["search_ticks"] == int(log.ticks)  # the log is the whole search
    assert np.all(np.diff(summary["coverage_per_stage"]) > 0)


def test_a_log_build_is_deterministic_and_its_policy_scores(log_built):
    cfg, log, result = log_built
    again = M.build_from_log(SCENE, cfg, log, progress=False)
    for a, b in zip(jax.tree.leaves(result), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    starts = ev.make_starts(SCENE, PARAMS, 500, seed=3)
    assert ev.evaluate(SCENE, PARAMS, starts, result.policy)["success_rate"] > 0.5
