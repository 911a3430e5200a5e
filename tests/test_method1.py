"""Method 1 on the toy world (Simulation I): stage structure, determinism, policy."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.params import GridParams, ParamError
from sensorseg_jax.scenes import make_scene
from sensorseg_jax.sensing.obs import Obs
from tests.fresh_python import COUNT_COMPILES, last_json_line

SCENE = make_scene("gridworld")
PARAMS = GridParams()
# The toy world re-decides on every state change (its best rule: see the policy test below).
CFG = M.Method1Config(
    action_ticks=100,
    rollouts_per_stage=8192,
    coverage_samples=4096,
    max_stages=4,
    lost_rollouts=16,
    switch_on="state_change",
)


@pytest.fixture(scope="module")
def built():
    return M.build(SCENE, PARAMS, CFG, jax.random.PRNGKey(0), progress=False)


def stage_states(result, stage):
    ells = result.policy.ells
    keep = np.asarray(ells.active) & (np.asarray(ells.rank) == stage)
    return [
        (SCENE.primitive_names[int(a)], np.asarray(ells.mean[j]))
        for j, a in zip(np.flatnonzero(keep), np.asarray(result.policy.actions)[keep])
    ]


def test_stage_one_states_lie_on_the_side_their_action_points_from(built):
    centre = PARAMS.size / 2
    states = stage_states(built, 1)
    assert sorted(a for a, _ in states) == ["down", "left", "right", "up"]
    for action, (x, y) in states:
        side = {"up": centre - y, "down": y - centre, "right": centre - x, "left": x - centre}[
            action
        ]
        across = abs(x - centre) if action in ("up", "down") else abs(y - centre)
        assert side > 2 * PARAMS.goal_radius, (action, x, y)  # moving `action` heads to the goal
        assert across < PARAMS.goal_radius  # in the goal's band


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
    assert summary["search_ticks"] == int(np.asarray(built.build.stage_ticks).sum()) + int(
        built.lost_ticks
    )
    assert np.all(np.diff(summary["coverage_per_stage"]) > 0)


def test_same_seed_gives_identical_states_and_another_seed_does_not(built):
    again = M.build(SCENE, PARAMS, CFG, jax.random.PRNGKey(0), progress=False)
    for a, b in zip(jax.tree.leaves(built), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = M.build(SCENE, PARAMS, CFG, jax.random.PRNGKey(1), progress=False)
    assert not np.array_equal(
        np.asarray(other.policy.ells.mean), np.asarray(built.policy.ells.mean)
    )


def test_jitted_scan_build_vmaps_over_seeds_and_matches_the_driver(built):
    build_fn = jax.jit(jax.vmap(M.make_build(SCENE, PARAMS, CFG)))
    both = build_fn(jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)]))
    first = jax.tree.map(lambda x: x[0], both)
    np.testing.assert_array_equal(
        np.asarray(first.policy.ells.active), np.asarray(built.policy.ells.active)
    )
    np.testing.assert_allclose(
        np.asarray(first.policy.ells.mean), np.asarray(built.policy.ells.mean), rtol=1e-6
    )
    np.testing.assert_array_equal(
        np.asarray(first.build.stage_ticks), np.asarray(built.build.stage_ticks)
    )


def test_batched_build_gives_each_member_what_build_gives_it_alone(monkeypatch):
    """The sweeps' `build_batch` (each stage one vmapped call) over two points that differ in a
    world leaf (the goal's radius) and the key: member by member, the states of `build` run
    alone. The first member finishes after one stage with 4 states, the second after two with
    8. Catches a batch that shares one member's params or key with the other, and a loop that
    stops when the first member finishes (mutation runs: each caught)."""
    monkeypatch.setattr(E, "MIN_COMPACT_SIZE", 2)  # compact sizes that differ between members
    cfg = dataclasses.replace(CFG, coverage_threshold=0.25)
    points = [
        (dataclasses.replace(PARAMS, goal_radius=8.0), cfg, jax.random.PRNGKey(0)),
        (PARAMS, cfg, jax.random.PRNGKey(1)),
    ]
    stacked = [jax.tree.map(lambda *a: jnp.stack(a), *col) for col in zip(*points)]
    both = M.build_batch(SCENE, *stacked)
    assert [int(n) for n in both.build.num_stages] == [1, 2]
    for i, (params, cfg, key) in enumerate(points):
        alone = M.build(SCENE, params, cfg, key, progress=False)
        member = jax.tree.map(lambda x: x[i], both)
        for name in ("active", "rank"):
            np.testing.assert_array_equal(
                np.asarray(getattr(member.policy.ells, name)),
                np.asarray(getattr(alone.policy.ells, name)),
            )
        for name in ("mean", "cov", "whiten"):  # the vmapped fit: equal to rounding
            np.testing.assert_allclose(
                np.asarray(getattr(member.policy.ells, name)),
                np.asarray(getattr(alone.policy.ells, name)),
                rtol=1e-5,
                atol=1e-6,
            )
        for name in ("stage_ticks", "stage_points", "num_stages", "transitions"):
            np.testing.assert_array_equal(
                np.asarray(getattr(member.build, name)), np.asarray(getattr(alone.build, name))
            )
        np.testing.assert_array_equal(
            np.asarray(member.policy.lost_actions), np.asarray(alone.policy.lost_actions)
        )


@pytest.mark.parametrize(
    "switch_on, floor", [("state_change", 0.95), ("lower_or_leave", 0.95), ("lower_stage", 0.75)]
)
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


def _walk(policy, path):
    """(ticks held, primitive) after each tick of `policy` along the positions `path`."""
    obs0 = SCENE.state_at(path[0], PARAMS).obs
    carry, out = policy.init(obs0), []
    for pos in path:
        prim, carry = policy.act(carry, SCENE.state_at(pos, PARAMS).obs, None)
        out.append((int(carry.ticks), int(prim)))
    return out


def test_fixed_length_actions_decide_every_tick(built):
    """With action_ticks = 1 (the fixed-length reference) every tick is a decision: the held
    count restarts at 1 and the primitive is the current state's, also where no rule ends
    the action (x standing still in one state, then crossing into other states)."""
    path = [[50.0, 20.0]] * 4 + [[50.0 + 6 * k, 20.0 + 2 * k] for k in range(1, 8)]
    own = [
        int(built.policy.actions[built.policy.state_of(SCENE.state_at(p, PARAMS).obs)])
        for p in path
    ]
    assert len(set(own)) > 1  # the path crosses states with other actions
    fixed = _walk(dataclasses.replace(built.policy, action_ticks=jnp.int32(1)), path)
    assert [t for t, _ in fixed] == [1] * len(path)
    assert [a for _, a in fixed] == own
    # the same walk with the construction interval holds the first action: the checks above see it
    held = _walk(built.policy, path)
    assert [t for t, _ in held[:4]] == [1, 2, 3, 4] and [a for _, a in held[:4]] == own[:1] * 4


def test_config_errors_name_the_field():
    with pytest.raises(ParamError, match="rollouts_per_stage"):
        M.Method1Config(rollouts_per_stage=0).validate()
    with pytest.raises(ParamError, match="action_ticks"):
        M.Method1Config(action_ticks=0).validate()
    with pytest.raises(ParamError, match="coverage_threshold"):
        M.Method1Config(coverage_threshold=1.5).validate()


def test_one_tick_states_from_transitions_hug_the_goal():
    cfg = M.Method1Config(
        action_ticks=1,
        explore_envs=2048,
        explore_ticks=100,
        max_stages=3,
        coverage_samples=2048,
        lost_rollouts=16,
        min_points=10,
    )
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
    log = M.MotionLog(
        x=jnp.zeros((4, 5, 2)),
        observed=jnp.array(observed),
        running=jnp.array(running),
        scored=jnp.array(scored),
        code=jnp.zeros((4, 5), jnp.int32),
        prim=jnp.zeros(4, jnp.int32),
    )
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
    assert (
        int(log.num_vectors) == per_run.sum()
        and int(log.ticks) == np.asarray(log.running)[:, :-1].sum()
    )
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
    for action, (x, y) in stage_states(
        result, 1
    ):  # moving `action` from the mean heads to the goal
        side = {"up": centre - y, "down": y - centre, "right": centre - x, "left": x - centre}[
            action
        ]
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


# ---- the decision rules of Method1Policy.act, on hand-made ellipsoids ----


def _disc(centre, radius):
    """A 2-D ellipsoid that is the disc of `radius` around `centre` (Delta <= m + 2 = 4)."""
    cov = np.eye(2, dtype=np.float32) * radius**2 / 4.0
    return (
        np.asarray(centre, np.float32),
        cov,
        np.linalg.inv(np.linalg.cholesky(cov)).astype(np.float32),
    )


def hand_policy(switch_on, lost_switch=True, action_ticks=100):
    """A: stage 1 at (0, 0) r 1; B, C: stage 2 at (3, 0) and (5, 0), r 1.5 (they overlap
    around x = 4); D: stage 3 at (3, 3) r 1. Slot j takes primitive j; lost codes 0, 1, 2
    take primitives 4, 5, 6."""
    discs = [_disc((0, 0), 1.0), _disc((3, 0), 1.5), _disc((5, 0), 1.5), _disc((3, 3), 1.0)]
    ells = E.Ellipsoids(
        mean=jnp.asarray(np.stack([d[0] for d in discs])),
        cov=jnp.asarray(np.stack([d[1] for d in discs])),
        whiten=jnp.asarray(np.stack([d[2] for d in discs])),
        active=jnp.ones(4, bool),
        rank=jnp.array([1, 2, 2, 3], jnp.int32),
    )
    # per-slot / per-code run lengths (the `overrun` reading, off here), where the policy has them
    runs = {
        name: jnp.full(n, action_ticks, jnp.int32)
        for name, n in (("slot_ticks", 4), ("lost_ticks", 3))
        if name in {f.name for f in dataclasses.fields(M.Method1Policy)}
    }
    return M.Method1Policy(
        ells=ells,
        actions=jnp.arange(4, dtype=jnp.int32),
        lost_actions=jnp.array([4, 5, 6], jnp.int32),
        action_ticks=jnp.int32(action_ticks),
        switch_on=switch_on,
        lost_switch=lost_switch,
        **runs,
    )


def seen(x):
    return Obs(
        x=jnp.asarray(x, jnp.float32), visible=jnp.array([True]), side=jnp.array([1], jnp.int32)
    )


def lost(side):
    return Obs(
        x=jnp.zeros(2, jnp.float32), visible=jnp.array([False]), side=jnp.array([side], jnp.int32)
    )


def _decides(policy, first, then, ticks=1):
    """Act on `first` (a decision: the policy starts with none held), hold for `ticks`, then act
    on `then`: whether that is a decision (the held count restarts) and the primitive."""
    carry = policy.init(first)
    prim0, carry = policy.act(carry, first, None)
    for _ in range(ticks - 1):
        prim0, carry = policy.act(carry, first, None)
    prim, after = policy.act(carry, then, None)
    return bool(after.ticks == 1), int(prim), int(prim0)


RULES = ("lower_stage", "lower_or_leave", "stage_change", "state_change")


@pytest.mark.parametrize(
    "case, then, decide, new_prim",
    [
        # in C only: the same stage, another state, B left       (C's primitive is 2)
        ("same stage, B left", [4.8, 0.0], (False, True, False, True), 2),
        # in D only: a higher stage, B left
        ("higher stage", [3.0, 2.2], (False, True, True, True), 3),
        # still inside B, but C is nearer: the owner changes, the stage and B's ellipsoid do not
        ("owner changes inside B", [4.2, 0.0], (False, False, False, True), 2),
        # in A: a lower stage ends the action under every rule
        ("lower stage", [0.5, 0.0], (True, True, True, True), 0),
        # outside every state, B still the nearest: only leaving B ends the action (B's own primitive)
        ("left every state", [3.0, -2.0], (False, True, False, False), 1),
    ],
)
def test_each_switch_rule_decides_as_documented(case, then, decide, new_prim):
    """Every pair of rules decides differently in at least one of these cases (held in B)."""
    for rule, want in zip(RULES, decide):
        got, prim, first = _decides(hand_policy(rule), seen([3.0, 0.0]), seen(then), ticks=3)
        assert first == 1, (case, rule)  # B's primitive was held
        assert got == want, (case, rule)
        assert prim == (new_prim if want else 1), (case, rule)


def test_a_decision_outside_every_state_ends_in_the_first_state_entered():
    for rule in RULES:  # chosen outside every state (the nearest is B): entering B ends it
        got, prim, first = _decides(
            hand_policy(rule), seen([3.0, -2.0]), seen([3.0, -1.0]), ticks=3
        )
        assert first == 1 and got and prim == 1, rule
    for rule in RULES[:3]:  # still outside: the action goes on (state_change re-decides there)
        assert _decides(hand_policy(rule), seen([3.0, -2.0]), seen([3.0, -2.1]), ticks=3)[:2] == (
            False,
            1,
        ), rule


def test_the_lost_switch_and_the_interval():
    for rule in RULES:
        # the view is lost: the lost code's primitive (lost right: code 2 -> primitive 6)
        got, prim, _ = _decides(hand_policy(rule), seen([3.0, 0.0]), lost(+1), ticks=3)
        assert (got, prim) == (True, 6), rule
        without = _decides(
            hand_policy(rule, lost_switch=False), seen([3.0, 0.0]), lost(+1), ticks=3
        )
        assert without[:2] == (False, 1), rule  # without the switch no rule ends it out of view
        # lost left, then lost right: a change of lost code ends the action only with the switch
        assert _decides(hand_policy(rule), lost(-1), lost(+1), ticks=3)[:2] == (True, 6), rule
        assert _decides(hand_policy(rule, lost_switch=False), lost(-1), lost(+1), ticks=3)[:2] == (
            False,
            5,
        ), rule
        assert _decides(hand_policy(rule), lost(-1), lost(-1), ticks=3)[:2] == (False, 5), rule
        # the construction interval ends any action: held 3 ticks of 3, the next tick decides
        assert _decides(
            hand_policy(rule, action_ticks=3), seen([3.0, 0.0]), seen([4.8, 0.0]), ticks=3
        )[:2] == (True, 2), rule
        assert _decides(
            hand_policy(rule, action_ticks=3), seen([3.0, 0.0]), seen([4.2, 0.0]), ticks=2
        )[:2] == (rule == "state_change", 2 if rule == "state_change" else 1), rule


_COMPILED_BY_BUILD = (
    COUNT_COMPILES
    + """
from tests.test_method1 import CFG, M, PARAMS, SCENE
key = jax.random.PRNGKey(0)
names.clear()
result = M.build(SCENE, PARAMS, CFG, key, progress=False)
M.summary(SCENE, CFG, result), result.policy.compact()
print(json.dumps(names))
"""
)


def test_build_compiles_its_named_programs_and_no_host_glue():
    """A fresh process's build, summary and compact compile the construction's own programs and
    almost nothing else: the host-side glue (zeros, compaction, counts, key rows) runs in numpy,
    since each small eager op compiles an XLA program of its own (0.05-1 s, every run: below
    the persistent cache's threshold). Mutations caught: `ellipsoids.compact` gathering with
    `a[order]` (gather programs), `init_build` with `jnp.zeros` (broadcast_in_dim programs)."""
    names = last_json_line(_COMPILED_BY_BUILD)
    own = {"coverage_sample", "stage", "lost_actions"}
    assert own <= set(names), names
    glue = {n: c for n, c in names.items() if n not in own}
    # the key split and one scalar conversion remain
    assert sum(glue.values()) <= 2, f"small programs compiled by host-side glue: {glue}"
