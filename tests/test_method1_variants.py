"""Method 1's variants beyond the paper (issue 22), each on a hand-made case.

- `precision_radius` / boundary="precision": the largest radius whose starts kept the promise
  often enough (mutation caught: the radius taken where precision first drops, or m + 2 kept);
- `overrun`: a held action ends after its state's longest built run (mutation: the limit
  ignored, i.e. the interval kept);
- `with_action` / `action_of` / `decision_states`: the map a search edits (mutation: a lost
  code's index off by one);
- `search_actions`: never lowers the goals on its own starts, and finds the one primitive
  that scores (mutation: keeping the worse primitive on a strict gain); its candidates, run
  side by side, score what each scores alone (mutations: keys per copy, leaves all shared);
- `Method1QPolicy`: greedy on Q over `state_of`, held until the state changes.
- `search_method1_actions`: its starts are the scene's own draw, one jitted program (mutation:
  the reset run eagerly, about 120 small programs a row).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.methods import action_search as AS
from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.params import GridParams, ParamError
from sensorseg_jax.scenes import make_scene
from sensorseg_jax.scenes.base import GOAL
from sensorseg_jax.sensing.obs import Obs
from tests.fresh_python import COUNT_COMPILES, last_json_line


def _discs(centres, radius):
    """Circles of `radius` as concentration ellipsoids in 2-D: Delta <= 4 at |x - c| <= radius."""
    m = 2
    cov = np.eye(m) * radius**2 / (m + 2)
    whiten = np.linalg.inv(np.linalg.cholesky(cov))
    k = len(centres)
    return E.Ellipsoids(
        mean=jnp.asarray(centres, jnp.float32),
        cov=jnp.asarray(np.stack([cov] * k), jnp.float32),
        whiten=jnp.asarray(np.stack([whiten] * k), jnp.float32),
        active=jnp.ones(k, bool),
        rank=jnp.arange(1, k + 1, dtype=jnp.int32),
    )


def _policy(slot_ticks=(3, 50), overrun=True):
    return M.Method1Policy(
        ells=_discs([[0.0, 0.0], [5.0, 0.0]], 1.0),
        actions=jnp.array([0, 1], jnp.int32),
        lost_actions=jnp.array([2, 3, 1], jnp.int32),
        action_ticks=jnp.int32(100),
        slot_ticks=jnp.asarray(slot_ticks, jnp.int32),
        lost_ticks=jnp.array([0, 2, 2], jnp.int32),
        overrun=overrun,
    )


def _seen(x):
    return Obs(
        x=jnp.asarray(x, jnp.float32), visible=jnp.array([True]), side=jnp.array([1], jnp.int32)
    )


def test_precision_radius_is_the_largest_radius_that_keeps_the_promise():
    # Sorted by delta: S F S S S F F F (S = the primitive reached its target). Running precision:
    # 1, .5, .67, .75, .8, .67, .57, .5. With min_precision 0.6 the largest radius is delta = 6
    # (4 of 6): not 1, before the precision first dips below 0.6, and not the boundary.
    delta = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0])
    success = jnp.array([1, 0, 1, 1, 1, 0, 0, 0], bool)
    tried = jnp.ones(8, bool)
    r = M.precision_radius(delta, tried, success, boundary=7.5, min_precision=0.6, min_points=1)
    assert float(r) == 6.0
    # the boundary caps it; too few successes give no radius; untried starts do not count
    assert float(M.precision_radius(delta, tried, success, 4.5, 0.5, 1)) == 4.0
    assert float(M.precision_radius(delta, tried, success, 7.5, 0.6, 5)) == 0.0
    assert float(M.precision_radius(delta, tried & success, success, 7.5, 0.99, 1)) == 5.0


def test_precision_boundary_shrinks_the_ellipsoid_about_its_centre():
    """A stage whose successes fill the disc |x| <= 2 but only the inner |x| <= 1 keeps the promise
    for most starts: the precision state is the inner disc (same centre, 1/4 of the area)."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, size=(20000, 2))
    x = x[np.linalg.norm(x, axis=1) <= 2].astype(np.float32)
    inner = np.linalg.norm(x, axis=1) <= 1
    success = inner | (rng.uniform(size=len(x)) < 0.2)  # 100 % inside r = 1, 20 % outside
    cfg = M.Method1Config(boundary="precision", min_precision=0.8, min_points=20)
    prims = np.zeros(len(x), np.int32)
    mean, cov, whiten, ok = jax.vmap(
        lambda a: E.fit(jnp.asarray(x), jnp.asarray(success), jnp.ones(2), 0.0, 20)
    )(jnp.arange(1))
    mean2, cov2, whiten2, ok2 = M._shrink(
        mean,
        cov,
        whiten,
        ok,
        jnp.asarray(x),
        jnp.asarray(prims),
        jnp.ones(len(x), bool),
        jnp.asarray(success),
        cfg,
    )
    assert bool(ok2[0]) and np.allclose(mean2, mean)
    ell = E.Ellipsoids(
        mean=mean2, cov=cov2, whiten=whiten2, active=ok2, rank=jnp.ones(1, jnp.int32)
    )
    inside = np.asarray(E.inside_any_batch(ell, jnp.asarray(x)))
    assert np.mean(np.asarray(success)[inside]) >= 0.8  # what the rule promises
    assert 0.8 < inside.sum() / inner.sum() < 1.45  # about the inner disc
    assert np.allclose(
        np.asarray(cov2[0]) @ np.asarray(whiten2[0]).T @ np.asarray(whiten2[0]),
        np.eye(2),
        atol=1e-4,
    )
    with pytest.raises(ParamError, match="boundary='tight'"):
        M.Method1Config(boundary="tight").validate()
    with pytest.raises(ParamError, match="min_precision=1.5"):
        M.Method1Config(min_precision=1.5).validate()


def _hold(policy, obs, ticks):
    carry = policy.init(obs)
    decisions = []
    for _ in range(ticks):
        _, carry = policy.act(carry, obs, None)
        decisions.append(int(carry.ticks) == 1)
    return decisions


def test_overrun_ends_an_action_after_its_states_longest_built_run():
    # Slot 1 (stage 2, built runs up to 50 ticks) held at x = (5, 0), where no lower stage is entered:
    # the paper's rule holds it for the interval (100); overrun re-decides every 50 ticks.
    x = [5.0, 0.0]
    with_overrun = _hold(_policy(slot_ticks=(3, 50)), _seen(x), 120)
    without = _hold(_policy(slot_ticks=(3, 50), overrun=False), _seen(x), 120)
    assert [i for i, d in enumerate(with_overrun) if d] == [0, 50, 100]
    assert [i for i, d in enumerate(without) if d] == [0, 100]
    # the limit is the state's own: slot 0 (3 ticks) re-decides every 3
    assert [i for i, d in enumerate(_hold(_policy(), _seen([0.0, 0.0]), 10)) if d] == [0, 3, 6, 9]


def test_the_map_a_search_edits():
    pol = _policy()
    K = 2
    assert pol.decision_states() == [0, 1, K + 1, K + 2]
    assert [pol.action_of(s) for s in pol.decision_states()] == [0, 1, 3, 1]
    edited = jax.jit(lambda p, s, a: p.with_action(s, a))(pol, jnp.int32(K + 1), jnp.int32(7))
    assert np.asarray(edited.lost_actions).tolist() == [2, 7, 1] and np.asarray(
        edited.actions
    ).tolist() == [0, 1]
    edited = edited.with_action(1, 5)
    assert np.asarray(edited.actions).tolist() == [0, 5] and edited.action_of(K + 1) == 7


GRID = make_scene("gridworld")
GRID_PARAMS = GridParams()


def _one_state_policy(action_ticks, switch_on="lower_stage"):
    """One stage-1 state over the whole toy world, taking "up" (primitive 0)."""
    ells = E.Ellipsoids(
        mean=jnp.zeros((1, 2)) + GRID_PARAMS.size / 2,
        cov=jnp.eye(2)[None] * 1e4,
        whiten=jnp.eye(2)[None] * 1e-2,
        active=jnp.ones(1, bool),
        rank=jnp.ones(1, jnp.int32),
    )
    return M.Method1Policy(
        ells=ells,
        actions=jnp.array([0], jnp.int32),
        lost_actions=jnp.zeros(3, jnp.int32),
        action_ticks=jnp.int32(action_ticks),
        switch_on=switch_on,
    )


def test_search_finds_the_primitive_that_scores_and_never_loses_goals():
    """The toy world with one state covering everything: of the 4 primitives, the search must pick
    the one whose repetition reaches the goal from most starts, and its goals never fall."""
    pol = _one_state_policy(action_ticks=1, switch_on="state_change")
    starts = GRID.reset_batch(jax.random.PRNGKey(3), GRID_PARAMS, 256)
    found, log = AS.search_actions(
        GRID,
        GRID_PARAMS,
        pol,
        lambda p, s, a: p.with_action(s, a),
        lambda p, s: p.action_of(s),
        [0],
        starts,
        AS.SearchConfig(sweeps=2),
        progress=False,
    )
    goals = [
        ev.summarize(ev.run_trials(GRID, GRID_PARAMS, starts, pol.with_action(0, a)))["successes"]
        for a in range(GRID.num_primitives)
    ]
    assert found.action_of(0) == int(np.argmax(goals))
    assert log["goals_before_each_state"] == sorted(log["goals_before_each_state"])
    assert log["goals_before_each_state"][-1] == max(goals)
    assert log["search_ticks"] > 0 and all(c["goals"][1] > c["goals"][0] for c in log["changes"])
    with pytest.raises(ParamError, match="sweeps=0"):
        AS.SearchConfig(sweeps=0).validate()


def test_candidates_side_by_side_score_what_each_scores_alone():
    """The search runs its A candidates as one flat batch, a policy per trial, and gathers the
    trials still running into ever smaller batches. Each candidate's goals and ticks must equal
    its own `run_trials` on the starts, for a policy that draws random primitives from its keys,
    in a small field where the trials end at many different ticks (mutations caught: every copy
    of the starts drawing its own keys, i.e. `key_block` ignored; the differing leaves taken as
    shared; the gathered trials drawing the first keys instead of their own; a batch shrunk
    below the trials still running)."""
    from sensorseg_jax.learning.policy import EpsilonPolicy

    small = GridParams(size=10.0, goal_radius=2.5, trial_ticks=200)
    base = _one_state_policy(action_ticks=1, switch_on="state_change")
    pol = EpsilonPolicy(base=base, epsilon=jnp.float32(0.8), num_primitives=GRID.num_primitives)
    set_action = lambda p, s, a: p.replace(base=p.base.with_action(s, a))  # noqa: E731
    starts = GRID.reset_batch(jax.random.PRNGKey(4), small, 64)
    score = AS._candidates_fn(GRID, small, set_action, GRID.num_primitives)
    goals, ticks = (np.asarray(a) for a in score(starts, pol, jnp.int32(0)))
    lengths = []
    for a in range(GRID.num_primitives):
        alone = ev.run_trials(GRID, small, starts, set_action(pol, 0, a))
        assert goals[a] == int(jnp.sum(alone.event == GOAL)), a
        assert ticks[a] == int(jnp.sum(alone.t)), a
        lengths += np.asarray(alone.t).tolist()
    assert len(set(goals.tolist())) > 1  # the candidates differ: a shared map would not
    assert np.median(lengths) < 100 < max(lengths)  # trials end apart: the batch shrinks


def test_q_policy_is_greedy_on_its_state_and_holds_until_it_changes():
    states = _policy()
    q = jnp.zeros((2 + 3, 8)).at[0, 6].set(1.0).at[1, 2].set(1.0)
    pol = M.Method1QPolicy(states=states, q=q)
    carry = pol.init(_seen([0.0, 0.0]))
    prim, carry = pol.act(carry, _seen([0.0, 0.0]), None)
    assert int(prim) == 6
    # a new state: a new decision there
    prim, carry = pol.act(carry, _seen([5.0, 0.0]), None)
    assert int(prim) == 2


def test_method1_search_tries_the_most_visited_states_first():
    """Two states splitting the toy world at x = 30: most starts lie in the right one, so it goes
    first (mutation caught: the states taken in slot order)."""
    ells = _discs([[15.0, 50.0], [65.0, 50.0]], 1.0)
    ells = ells.replace(
        cov=ells.cov * jnp.array([225.0, 1225.0])[:, None, None],
        whiten=ells.whiten / jnp.array([15.0, 35.0])[:, None, None],
    )
    pol = M.Method1Policy(
        ells=ells,
        actions=jnp.array([0, 0], jnp.int32),
        lost_actions=jnp.zeros(3, jnp.int32),
        action_ticks=jnp.int32(1),
        switch_on="state_change",
    )
    found, log = AS.search_method1_actions(
        GRID, GRID_PARAMS, pol, jax.random.PRNGKey(1), AS.SearchConfig(trials=128), progress=False
    )
    assert sorted(log["order"]) == pol.decision_states()
    assert log["visits"] == sorted(log["visits"], reverse=True) and log["visits"][0] > 0
    assert log["order"][0] == 1
    assert log["search_ticks"] > 0


def test_diagnosis_counts_every_trial_end_and_measures_over_coverage():
    """One stage-1 state over the whole toy world taking "up": every trial ends under it or a lost
    code, and its over-coverage is the share of starts from which repeating "up" misses the goal
    (mutation caught: success counted from the first tick, or ends not attributed)."""
    from sensorseg_jax.methods import method1_diagnosis as D

    pol = _one_state_policy(action_ticks=GRID_PARAMS.trial_ticks)
    starts = GRID.reset_batch(jax.random.PRNGKey(2), GRID_PARAMS, 200)
    stats = D.execution_stats(GRID, GRID_PARAMS, starts, pol)
    assert sum(int(v.sum()) for v in stats["ended"].values()) == 200
    goals = ev.summarize(ev.run_trials(GRID, GRID_PARAMS, starts, pol))["successes"]
    assert int(stats["ended"]["goal"].sum()) == goals and stats["decisions"][0] >= 200
    cover = D.over_coverage(
        GRID, GRID_PARAMS, pol, jax.random.PRNGKey(2), 200, GRID_PARAMS.trial_ticks
    )
    assert cover["owned"][0] == 200 and cover["inside_share"] == 1.0
    assert cover["broken_share"][0] == pytest.approx(1 - goals / 200)


def test_lost_view_states_decide_a_lost_vector_by_its_own_code():
    """lost_views="states" (issue 23): a lost vector inside a lost-view state of its own lost code
    takes that state's primitive; outside, or under another code, the code's primitive.
    Catches: the code mask dropped (a state of code 1 deciding for code 2); `inside` ignored
    (the nearest lost-view state deciding everywhere)."""
    lost_ells = _discs([[0.0, 0.0], [5.0, 0.0]], 1.0).replace(rank=jnp.array([1, 2], jnp.int32))
    policy = _policy(overrun=False).replace(
        lost_ells=lost_ells, lost_slot_actions=jnp.array([4, 5], jnp.int32)
    )

    def lost(x, side):
        return Obs(
            x=jnp.asarray(x, jnp.float32), visible=jnp.array([False]), side=jnp.array([side])
        )

    def first(obs):
        return int(policy.act(policy.init(obs), obs, jax.random.PRNGKey(0))[0])

    # one object: code 1 = lost left, 2 = lost right (lost_actions [2, 3, 1])
    assert first(lost([0.2, 0.0], -1)) == 4  # inside code 1's state
    assert first(lost([0.2, 0.0], 1)) == 1  # the same x under code 2: code 2's primitive
    assert first(lost([5.1, 0.0], 1)) == 5  # inside code 2's state
    assert first(lost([2.5, 0.0], -1)) == 3  # outside every state: code 1's primitive
    assert first(_seen([0.1, 0.0])) == 0  # in view: the in-view states, as before
    # the action search sees them as states of their own (K = 2 slots, 3 codes, then these)
    assert int(policy.state_of(lost([0.2, 0.0], -1))) == 5
    assert int(policy.state_of(lost([2.5, 0.0], -1))) == 2 + 1  # K + its code
    assert policy.decision_states() == [0, 1, 3, 4, 5, 6]
    assert policy.action_of(6) == 5
    policy = policy.with_action(5, 7)
    assert first(lost([0.2, 0.0], -1)) == 7 and first(lost([5.1, 0.0], 1)) == 5


_COMPILED_BY_SEARCH_STARTS = (
    COUNT_COMPILES
    + """
import jax.numpy as jnp, numpy as np
from sensorseg_jax.methods import action_search as AS, ellipsoids as E, method1 as M
from sensorseg_jax.methods import method1_diagnosis
from sensorseg_jax.scenes import make_scene
scene = make_scene("paper")
params = scene.default_params().validate()
d = 5
pol = M.Method1Policy(
    ells=E.Ellipsoids(mean=jnp.zeros((1, d)), cov=jnp.eye(d)[None] * 1e6,
                      whiten=jnp.eye(d)[None] * 1e-3, active=jnp.ones(1, bool),
                      rank=jnp.ones(1, jnp.int32)),
    actions=jnp.zeros(1, jnp.int32),
    lost_actions=jnp.zeros(M.num_lost_codes(scene.num_objects), jnp.int32),
    action_ticks=jnp.int32(1), switch_on="state_change")
key = jax.random.PRNGKey(7)
seen = {}
class Drawn(Exception):
    pass
def stop(scene_, params_, starts, policy):
    seen["starts"] = starts
    raise Drawn
method1_diagnosis.execution_stats = stop
names.clear()
try:
    AS.search_method1_actions(scene, params, pol, key, AS.SearchConfig(trials=64), progress=False)
except Drawn:
    pass
drawn = dict(names)
alone = jax.jit(lambda k: scene.reset_batch(k, params, 64))(key)
same = all(np.array_equal(np.asarray(a), np.asarray(b))
           for a, b in zip(jax.tree.leaves(seen["starts"]), jax.tree.leaves(alone)))
print(json.dumps({"names": drawn, "same": same}))
"""
)


def test_search_draws_its_starts_as_one_program():
    """The action search's starts are the scene's own draw from its key, made by one jitted
    program (`search_starts`). Drawn eagerly, each jnp op of the reset compiled a program of its
    own: about 120 per `_plus` row, every run, since each is below the persistent cache's
    threshold. Mutation caught: `scene.reset_batch(key, params, trials)` called eagerly again."""
    out = last_json_line(_COMPILED_BY_SEARCH_STARTS)
    assert out["same"], "the search's starts are not the scene's draw from its key"
    names = out["names"]
    assert names.get("search_starts") == 1, names
    others = {n: c for n, c in names.items() if n != "search_starts"}
    assert sum(others.values()) <= 3, f"programs beside the one draw: {others}"
