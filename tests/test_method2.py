"""Method 2: merge rule, local regression, splitting, Q reuse (Eqs. 4/5), determinism, experiments."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.methods import local_models as lm
from sensorseg_jax.methods import method2 as m2
from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes import make_scene
from sensorseg_jax.sensing.obs import Obs

ROOT = Path(__file__).resolve().parents[1]


def _add(data, s, sdot, m, eps=0.1, beta=0.25, region=0):
    return lm.add_datum(
        data,
        jnp.asarray(s, jnp.float32),
        jnp.asarray(sdot, jnp.float32),
        m,
        region,
        True,
        0,
        eps,
        beta,
    )


# --- the merge rule ----------------------------------------------------------------------


def test_merge_rule_merges_close_same_primitive_and_registers_otherwise():
    data = lm.empty_data(8, 2)
    data, i0 = _add(data, [0.0, 0.0], [1.0, 0.0], m=0)
    assert int(i0) == 0 and int(data.size) == 1
    # Close (0.05 < eps = 0.1) and the same primitive: sdot <- (1 - beta) sdot + beta sdot_new.
    data, i1 = _add(data, [0.03, 0.04], [0.0, 2.0], m=0)
    assert int(i1) == 0 and int(data.size) == 1
    np.testing.assert_allclose(data.sdot[0], [0.75, 0.5], rtol=1e-6)
    np.testing.assert_allclose(data.s[0], [0.0, 0.0])  # the representative does not move
    assert float(data.count[0]) == 2.0
    # Close but another primitive: a new datum.
    data, i2 = _add(data, [0.03, 0.04], [0.0, 2.0], m=1)
    assert int(i2) == 1 and int(data.size) == 2
    # Same primitive but just beyond eps: a new datum.
    data, i3 = _add(data, [0.1001, 0.0], [5.0, 5.0], m=0)
    assert int(i3) == 2 and int(data.size) == 3
    np.testing.assert_allclose(data.sdot[0], [0.75, 0.5], rtol=1e-6)
    assert int(data.overflow) == 0


def test_eviction_rule_when_full():
    data = lm.empty_data(2, 1)
    data, _ = _add(data, [0.0], [1.0], m=0)
    data, _ = _add(data, [1.0], [1.0], m=1)
    # Full: a far observation of primitive 0 is merged into the nearest primitive-0 datum.
    data, i = _add(data, [5.0], [3.0], m=0, beta=0.5)
    assert int(i) == 0 and int(data.size) == 2 and int(data.overflow) == 1
    np.testing.assert_allclose(data.sdot[0], [2.0])
    # Full and no datum of primitive 2: dropped, counted.
    data, i = _add(data, [0.0], [3.0], m=2)
    assert int(i) == -1 and int(data.overflow) == 2
    cfg = m2.Method2Config(data_capacity=2, on_full="error")
    metrics = m2.TrialMetrics(
        *(jnp.zeros(1) for _ in range(10)),
        data_overflow=data.overflow[None],
        num_updates=jnp.zeros(1),
        td_error=jnp.zeros(1),
    )
    with pytest.raises(m2.CapacityError, match="data_capacity=2"):
        m2.check_capacity(cfg, metrics)
    assert m2.check_capacity(cfg.replace(on_full="evict"), metrics)["data_overflow"] == 2


# --- local linear models -------------------------------------------------------------------


def _linear_data(key, n, A, b, m=0, region=0, noise=0.0, centre=0.0, spread=0.3, capacity=None):
    d = A.shape[0]
    k1, k2 = jax.random.split(key)
    s = centre + spread * jax.random.normal(k1, (n, d))
    sdot = s @ A.T + b + noise * jax.random.normal(k2, (n, d))
    data = lm.empty_data(capacity or n, d)
    sl = slice(0, n)
    return data.replace(
        s=data.s.at[sl].set(s),
        sdot=data.sdot.at[sl].set(sdot),
        m=data.m.at[sl].set(m),
        region=data.region.at[sl].set(region),
        valid=data.valid.at[sl].set(True),
        count=data.count.at[sl].set(1.0),
        observed=data.observed.at[sl].set(True),
    )


def test_regression_recovers_known_A_and_b_and_the_noise_variance():
    A = jnp.array([[0.1, -0.2, 0.0], [0.05, 0.0, 0.3], [0.0, 0.1, -0.1]])
    b = jnp.array([0.01, -0.02, 0.03])
    data = _linear_data(jax.random.PRNGKey(0), 400, A, b, m=1)
    fit = jax.jit(lm.fit_models, static_argnums=(1, 2))
    models = fit(data, 2, 3, 1e-9)
    np.testing.assert_allclose(models.A[0, 1], A, atol=1e-4)
    np.testing.assert_allclose(models.b[0, 1], b, atol=1e-4)
    assert float(models.var[0, 1]) < 1e-9 and float(models.n[0, 1]) == 400
    assert float(models.n[0, 0]) == 0 and float(models.n[1, 1]) == 0
    # With noise the unbiased residual variance estimates d * sigma^2.
    sigma = 0.02
    noisy = _linear_data(jax.random.PRNGKey(1), 4000, A, b, m=1, noise=sigma)
    v = float(fit(noisy, 2, 3, 1e-9).var[0, 1])
    assert abs(v / (3 * sigma**2) - 1) < 0.06


def _two_piece_region(noise=0.0):
    """One region, one primitive, two clusters with different linear laws."""
    A1, b1 = jnp.eye(2) * 0.1, jnp.array([0.02, 0.0])
    A2, b2 = -jnp.eye(2) * 0.1, jnp.array([-0.03, 0.01])
    d1 = _linear_data(jax.random.PRNGKey(2), 40, A1, b1, centre=-1.0, spread=0.1, noise=noise)
    d2 = _linear_data(jax.random.PRNGKey(3), 40, A2, b2, centre=1.0, spread=0.1, noise=noise)
    data = jax.tree.map(lambda a, c: jnp.concatenate([a, c]) if a.ndim else a, d1, d2)
    return data, jnp.arange(80) >= 40


def test_fit_observed_keeps_remembered_data_out_of_the_split_test():
    """Under a memory, remembered vectors change by the memory's own linear model. With
    `SplitRule.fit_observed`, only the data with every object in view are fitted and counted,
    so a region whose seen data follow two laws still splits however many perfectly linear
    remembered data it holds; by default (the paper's) those data dilute the variance below the
    threshold. Mutation caught: `fit_models` ignoring `observed_only` (counting every datum)."""
    seen, second = _two_piece_region()
    one = lm.fit_models(seen, 4, 2, ridge=1e-9)  # the odometry memory is such a global fit
    v_seen = float(one.var[0, 0])
    lin = _linear_data(jax.random.PRNGKey(4), 800, one.A[0, 0], one.b[0, 0], spread=1.0)
    lin = lin.replace(observed=jnp.zeros(800, bool))  # remembered: moved by that model
    data = jax.tree.map(lambda a, c: jnp.concatenate([a, c]) if a.ndim else a, seen, lin)
    every = lm.fit_models(data, 4, 2, ridge=1e-9)
    only = lm.fit_models(data, 4, 2, ridge=1e-9, observed_only=True)
    assert float(every.n[0, 0]) == 880 and float(only.n[0, 0]) == 80
    np.testing.assert_allclose(float(only.var[0, 0]), v_seen, rtol=1e-3)
    assert float(every.var[0, 0]) < v_seen / 5
    rule = lm.SplitRule(
        min_split_data=10, min_child_data=5, ridge=1e-9, policy_b=False, var_threshold=v_seen / 2
    )

    def regions(fit_observed):
        rule_ = rule.replace(fit_observed=fit_observed)
        return int(lm.segment(data, 1, rule_, region_capacity=4, num_primitives=2)[1])

    assert regions(False) == 1 and regions(True) >= 2


def test_split_happens_exactly_when_the_residual_variance_crosses_the_threshold():
    data, second = _two_piece_region()
    rule = lm.SplitRule(min_split_data=10, min_child_data=5, ridge=1e-9, policy_b=False)
    v = float(lm.fit_models(data, 4, 2, ridge=1e-9).var[0, 0])
    assert v > 1e-4
    above = rule.replace(var_threshold=v * (1 + 1e-3))
    d, nr, _, _, stats = lm.segment(data, 1, above, region_capacity=4, num_primitives=2)
    assert int(nr) == 1 and int(stats.splits_a) == 0
    below = rule.replace(var_threshold=v * (1 - 1e-3))
    d, nr, models, _, stats = lm.segment(data, 1, below, region_capacity=4, num_primitives=2)
    assert int(nr) == 2 and int(stats.splits_a) == 1
    # The cut is where the law changes, and each half is then fitted exactly.
    labels = np.asarray(d.region)
    assert len(set(labels[:40])) == 1 and len(set(labels[40:])) == 1 and labels[0] != labels[40]
    assert float(jnp.max(models.var[:2, 0])) < 1e-9


def test_split_refused_when_a_half_would_be_too_small():
    data, _ = _two_piece_region()
    rule = lm.SplitRule(
        var_threshold=1e-6, min_split_data=10, min_child_data=41, ridge=1e-9, policy_b=False
    )
    _, nr, _, refused, stats = lm.segment(data, 1, rule, region_capacity=4, num_primitives=2)
    assert int(nr) == 1 and int(stats.refused) == 1 and float(refused[0, 0]) == 80
    # Retried only after min_child_data more data: a second call does nothing.
    _, nr, _, _, stats = lm.segment(data, 1, rule, 4, 2, refused_at=refused)
    assert int(nr) == 1 and int(stats.refused) == 0


def test_policy_b_splits_goal_from_elsewhere_with_a_correct_model():
    # One linear law (policy A has nothing to split); outcomes differ between two clusters.
    A, b = jnp.eye(2) * 0.1, jnp.zeros(2)
    d1 = _linear_data(jax.random.PRNGKey(4), 30, A, b, centre=1.0, spread=0.3)
    d2 = _linear_data(jax.random.PRNGKey(5), 30, A, b, centre=-1.0, spread=0.3)
    data = jax.tree.map(lambda a, c: jnp.concatenate([a, c]) if a.ndim else a, d1, d2)
    near = jnp.arange(60) < 30
    data = data.replace(goal=jnp.where(near, 3.0, 0.0), other=jnp.where(near, 0.0, 2.0))
    rule = lm.SplitRule(var_threshold=1.0, min_split_data=10, min_child_data=5, ridge=1e-9)
    d, nr, _, _, stats = lm.segment(data, 1, rule, region_capacity=4, num_primitives=1)
    assert int(nr) == 2 and int(stats.splits_b) == 1 and int(stats.splits_a) == 0
    lab, near = np.asarray(d.region), np.asarray(near)
    goal_side = np.bincount(lab[near]).argmax()
    assert np.all(lab[near] == goal_side) and np.all(lab[~near] != goal_side)
    _, nr, _, _, _ = lm.segment(data, 1, rule.replace(policy_b=False), 4, 1)
    assert int(nr) == 1


# --- Q reuse, Eqs. (4) and (5) ------------------------------------------------------------


def test_q_reuse_on_a_hand_computed_example():
    # Old states 0, 1 -> new states 0, 1, 2 (capacity 3). Representatives: old 0 -> new 0 (x2),
    # old 0 -> new 2 (x1), old 1 -> new 1 (x3), old 1 -> new 2 (x3).
    old = jnp.array([0, 0, 0, 1, 1, 1, 1, 1, 1, 0])
    new = jnp.array([0, 0, 2, 1, 1, 1, 2, 2, 2, 0])
    valid = jnp.array([True] * 9 + [False])
    T = m2.transition_matrix(old, new, valid, 3)
    np.testing.assert_array_equal(T, [[2, 0, 1], [0, 3, 3], [0, 0, 0]])
    W = m2.reuse_weights(T)
    np.testing.assert_allclose(W, [[1, 0, 0.25], [0, 1, 0.75], [0, 0, 0]])
    # Q columns: 3 "go to state k" actions, then 2 state-free actions.
    Q = jnp.array(
        [[0.0, 0.4, 0.8, 1.0, -1.0], [0.2, 0.0, 0.6, 3.0, 2.0], [9.0, 9.0, 9.0, 9.0, 9.0]]
    )  # old state 2 does not exist: must not leak
    Qn = np.asarray(m2.reuse_q(Q, T))
    # Eq. (4) on the state-free actions: new 2 = 0.25 * old 0 + 0.75 * old 1.
    np.testing.assert_allclose(Qn[:, 3:], [[1.0, -1.0], [3.0, 2.0], [2.5, 1.25]])
    # Target columns map the same way: Q_new(i, k') = sum_j sum_k w_ji w_kk' Q_old(j, k).
    rows = np.array([[0.0, 0.4, 0.8], [0.2, 0.0, 0.6], [0.15, 0.1, 0.65]])  # W^T Q[:, :3]
    expect = np.stack([rows[:, 0], rows[:, 1], 0.25 * rows[:, 0] + 0.75 * rows[:, 1]], axis=1)
    np.testing.assert_allclose(Qn[:, :3], expect, atol=1e-6)


# --- actions and sensing --------------------------------------------------------------------


def test_encode_gives_lost_objects_constants_of_opposite_sign():
    scene = make_scene("paper")
    scale = jnp.asarray(scene.feature_scale)
    objs = jnp.asarray(m2.feature_objects(scene))
    x = jnp.array([27.0, 54.0, 48.0, -51.2, 0.5])
    left = Obs(x=x, visible=jnp.array([False, True]), side=jnp.array([-1, 1]))
    right = Obs(x=x, visible=jnp.array([False, True]), side=jnp.array([1, 1]))
    zl, zr = m2.encode(left, scale, objs, 2.0), m2.encode(right, scale, objs, 2.0)
    np.testing.assert_allclose(zl[:2], [-2.0, -2.0])
    np.testing.assert_allclose(zr[:2], [2.0, 2.0])
    np.testing.assert_allclose(zl[2:], x[2:] / scale[2:], rtol=1e-6)


def test_lost_vectors_keep_a_memory_scenes_features_and_the_constants_without_memory():
    """On a memory scene a lost object reads as its memory ("memory") or as the paper's constants;
    without memory (lost_side) it is always the constants, so the paper's runs stay as they were.
    Catches: the scene's memory kind ignored (zeros instead of constants without memory), or the
    memory replaced by constants on a memory scene."""
    from sensorseg_jax.scenes.memory import with_memory
    from sensorseg_jax.sensing.memory import MemoryConfig

    plain = make_scene("paper")
    memory = with_memory(plain, MemoryConfig(kind="last_seen"))
    cfg = m2.Method2Config()
    assert m2.lost_constants(cfg, plain) and m2.lost_constants(
        cfg.replace(lost_vectors="memory"), plain
    )
    assert not m2.lost_constants(cfg, memory)
    assert m2.lost_constants(cfg.replace(lost_vectors="constants"), memory)
    scale = jnp.asarray(memory.feature_scale)
    objs = jnp.asarray(m2.feature_objects(memory))
    x = jnp.array([27.0, 54.0, 48.0, -51.2, 0.5, 12.0, 0.0])  # ball last seen 12 ticks ago
    obs = Obs(x=x, visible=jnp.array([False, True]), side=jnp.array([-1, 1]))
    kept = m2.encode(obs, scale, objs, 2.0, m2.lost_constants(cfg, memory))
    np.testing.assert_allclose(kept, x / scale, rtol=1e-6)
    const = m2.encode(obs, scale, objs, 2.0, True)
    np.testing.assert_allclose(const[:2], [-2.0, -2.0])
    with pytest.raises(ParamError, match="lost_vectors='nosuch'"):
        cfg.replace(lost_vectors="nosuch").validate()


def test_eq3_picks_the_primitive_closest_to_the_desired_gradient():
    R, M, d = 2, 3, 2
    A = jnp.zeros((R, M, d, d))
    b = jnp.zeros((R, M, d)).at[1].set(jnp.array([[0.1, 0.0], [0.0, 0.1], [-0.1, 0.0]]))
    models = lm.LocalModels(A=A, b=b, n=jnp.ones((R, M)), var=jnp.zeros((R, M)))
    z = jnp.zeros(d)
    assert int(m2.desired_primitive(models, 1, z, jnp.array([0.0, 1.0]))) == 1
    assert int(m2.desired_primitive(models, 1, z, jnp.array([-1.0, 0.2]))) == 2
    # Action layout: R targets, M primitives, goal view.
    targets = jnp.array([[1.0, 0.0], [0.0, 0.0]])
    gv = jnp.array([0.0, 1.0])
    assert int(m2.primitive_for(0, 1, z, models, targets, gv)) == 0
    assert int(m2.primitive_for(R + 2, 1, z, models, targets, gv)) == 2
    assert int(m2.primitive_for(R + M, 1, z, models, targets, gv)) == 1
    mask = m2.action_mask(
        "goal", targets, jnp.array([True, True]), 1, z, jnp.bool_(True), jnp.bool_(True), M
    )
    np.testing.assert_array_equal(mask, [False, False, True, True, True, True])
    mask = m2.action_mask(
        "targets", targets, jnp.array([True, True]), 1, z, jnp.bool_(True), jnp.bool_(True), M
    )
    np.testing.assert_array_equal(mask, [True, False, False, False, False, False])
    lost = m2.action_mask(
        "goal", targets, jnp.array([True, True]), 1, z, jnp.bool_(False), jnp.bool_(True), M
    )
    np.testing.assert_array_equal(lost, [False, False, True, True, True, False])


# --- the whole learner -----------------------------------------------------------------------


def _tiny():
    cfg = m2.Method2Config(
        num_trials=3, data_capacity=128, region_capacity=6, max_splits=2, max_action_ticks=20
    )
    scene = make_scene("paper")
    params = scene.default_params().replace(trial_ticks=60)
    return cfg, scene, params


def test_same_seed_same_run():
    cfg, scene, params = _tiny()
    trainer = m2.make_trainer(cfg, scene, params)
    run = jax.jit(trainer.run)
    trials = jnp.arange(cfg.num_trials)
    (L1, m1), (L2, m2_), (L3, _) = (
        run(trainer.init(), jax.random.PRNGKey(7), trials),
        run(trainer.init(), jax.random.PRNGKey(7), trials),
        run(trainer.init(), jax.random.PRNGKey(8), trials),
    )
    for a, b in zip(jax.tree.leaves((L1, m1)), jax.tree.leaves((L2, m2_))):
        np.testing.assert_array_equal(a, b)
    assert int(m1.num_data[-1]) > 0
    assert not np.array_equal(L1.data.s, L3.data.s)


def test_update_counts_are_the_trials_q_updates():
    """Learner.updates counts every Q update per state-action, the terminal one included; with no
    splits (nothing copied between states) they sum to the trials' `num_updates`. Catches: the
    terminal update not counted, or an update counted at the wrong state-action (then the sum
    still holds, but the counts of a state never visited would move: checked below)."""
    cfg, scene, params = _tiny()
    cfg = cfg.replace(split=cfg.split.replace(var_threshold=1e9, policy_b=False), num_trials=4)
    trainer = m2.make_trainer(cfg, scene, params)
    L, met = jax.jit(trainer.train)(jax.random.PRNGKey(3))
    assert int(np.sum(met.num_updates)) > len(met.success)  # more than the terminal ones
    assert float(np.sum(L.updates)) == float(np.sum(met.num_updates))
    assert int(L.num_regions) == 1 and float(np.sum(L.updates[1:])) == 0.0
    assert np.all(np.isfinite(met.td_error)) and np.all(met.td_error >= 0)


def test_settle_ticks_keeps_only_data_whose_primitive_also_made_the_motion():
    """settle_ticks = s records a datum only after its primitive has run s ticks before it: more
    than a trial's ticks records nothing; each increase keeps a subset of the observations."""
    cfg, scene, params = _tiny()
    trainer = m2.make_trainer(cfg, scene, params)
    run = jax.jit(trainer.run)  # settle_ticks is an array field: one compilation serves all three
    sizes = []
    for s in (0, 2, 1000):
        L, _ = run(
            trainer.init(), jax.random.PRNGKey(7), jnp.arange(1), cfg.replace(settle_ticks=s)
        )
        sizes.append(float(jnp.sum(jnp.where(L.data.valid, L.data.count, 0.0))))
    assert sizes[0] > sizes[1] > 0 and sizes[2] == 0
    with pytest.raises(ParamError, match="settle_ticks=-1"):
        cfg.replace(settle_ticks=-1).validate()


@pytest.mark.slow
def test_chunks_match_one_scan_and_the_greedy_policy_runs_in_the_harness():
    cfg, scene, params = _tiny()
    cfg = cfg.replace(num_trials=4)
    trainer = m2.make_trainer(cfg, scene, params)
    L1, m1 = jax.jit(trainer.train)(jax.random.PRNGKey(7))
    run = jax.jit(trainer.run)
    L, a = run(trainer.init(), jax.random.PRNGKey(7), jnp.arange(0, 2))
    L, b = run(L, jax.random.PRNGKey(7), jnp.arange(2, 4))
    np.testing.assert_array_equal(np.concatenate([a.ticks, b.ticks]), m1.ticks)
    np.testing.assert_array_equal(L.data.sdot, L1.data.sdot)
    np.testing.assert_array_equal(L.Q, L1.Q)
    from sensorseg_jax.learning.evaluation import evaluate, make_starts

    pol = m2.Method2Policy.from_learner(L1, scene, cfg)
    out = evaluate(scene, params, make_starts(scene, params, 8, 0), pol)
    assert out["trials"] == 8 and out["successes"] + sum(out["failures"].values()) == 8


@pytest.mark.slow
def test_vmapped_learners_match_single_runs():
    cfg, scene, params = _tiny()
    cfg = cfg.replace(num_trials=2)
    train = m2.make_train(cfg, scene, params)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    cfgs = jax.tree.map(
        lambda *x: jnp.stack([jnp.asarray(v) for v in x]), cfg, cfg.replace(explore=0.5)
    )
    _, mb = jax.jit(jax.vmap(train))(keys, cfgs)
    _, m0 = jax.jit(train)(keys[0], cfg)
    _, m1 = jax.jit(train)(keys[1], cfg.replace(explore=0.5))
    np.testing.assert_array_equal(mb.ticks[0], m0.ticks)
    np.testing.assert_array_equal(mb.ticks[1], m1.ticks)
    np.testing.assert_array_equal(mb.num_data[1], m1.num_data)


# --- the experiments, end to end ---------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "name,extra",
    [
        ("fig13_incremental", ["final_num_states", "num_data", "search_ticks"]),
        ("fig15_env_change", ["recovery", "change_trial"]),
    ],
)
def test_experiment_smoke(tmp_path, name, extra):
    out = tmp_path / name
    subprocess.run(
        [sys.executable, "-m", f"experiments.{name}", "--smoke", "--out", str(out)],
        cwd=ROOT,
        check=True,
        timeout=240,
        capture_output=True,
    )
    res = json.loads((out / "results.json").read_text())
    for key in ["success_last20", "num_states", "success_rate", "config", "seed", *extra]:
        assert key in res, key
    n = res["trials"]
    assert len(res["success_last20"]) == n and len(res["num_states"]) == n
    assert all(0.0 <= s <= 1.0 for s in res["success_last20"])
    # success_last20 is the paper's measure: successes in the last 20 trials (fewer at the start).
    wins = np.asarray(res["success"])
    k = min(n, 20)
    assert res["success_last20"][-1] == pytest.approx(wins[-k:].sum() / k, abs=1e-4)
    assert res["success_last20_count"][-1] == wins[-20:].sum()
    assert res["headline"]["success_last20_mean"] == pytest.approx(
        np.mean(res["success_last20"][-n:]), abs=1e-3
    )
    assert 0.0 <= res["success_rate"] <= 1.0
    assert res["fov_deg"] == 65.0 and res["params"]["camera"]["fov_deg"] == 65.0
    assert res["total_wall_seconds"] > 0
    for png in res["figures"]:
        assert (out / png).stat().st_size > 1000
    if name == "fig13_incremental":  # the final Q-table, per state: what it can tell apart
        curve = res["checkpoints"]["curve"]  # the last trial is always a checkpoint
        assert curve[-1]["trial"] == n and res["scored_policy"] == "best"
        rates = [c["val_success_rate"] for c in curve]  # best: the earliest of the highest
        assert res["scored_after_trials"] == curve[int(np.argmax(rates))]["trial"]
        assert res["checkpoints"]["best_val_success_rate"] == max(rates)
        qt = res["q_table_final"]
        assert len(qt["states"]) == res["final_num_states"]
        for st in qt["states"]:
            choosable = (
                st["q"] if st["observed_data"] else st["q"][:-1]
            )  # approach: ball and goal in view
            assert len(st["q"]) == len(qt["actions"]) and st["best_q"] == pytest.approx(
                max(choosable), abs=1e-4
            )
            assert st["spread"] == pytest.approx(max(choosable) - min(choosable), abs=1e-3)
            assert 0 <= st["observed_data"] <= st["data"]
        assert sum(st["data"] for st in qt["states"]) == res["num_data"]


# --- the readings: reward and camera -------------------------------------------------------------


def test_reward_readings_switch_as_documented():
    from sensorseg_jax.scenes.base import BALL_OUT, GOAL, ROBOT_OUT, TIMEOUT

    v = -0.5  # max Q of the state a time-out leaves the robot in

    def target(event, **kw):
        cfg = m2.Method2Config(gamma=0.9, **kw).validate()
        return float(m2.terminal_target(cfg, jnp.int32(event), jnp.float32(v))), float(
            m2.step_reward(cfg)
        )

    # "action" (-0.1 per action) with a failure worth -0.1 for ever, -0.1 / (1 - gamma) = -1.
    assert target(GOAL) == (1.0, pytest.approx(-0.1))
    assert target(BALL_OUT)[0] == pytest.approx(-1.0) and target(ROBOT_OUT)[0] == pytest.approx(
        -1.0
    )
    assert target(TIMEOUT)[0] == pytest.approx(-0.1 + 0.9 * v)  # a time-out only truncates
    assert target(BALL_OUT, failure_value="once")[0] == pytest.approx(-0.1)
    # "failure": no reward per action, -0.1 once at a ball or robot out; a time-out bootstraps on 0.
    assert target(TIMEOUT, reward_on="failure", failure_value="once") == (
        pytest.approx(0.9 * v),
        0.0,
    )
    assert target(ROBOT_OUT, reward_on="failure", failure_value="once")[0] == pytest.approx(-0.1)
    assert target(GOAL, reward_on="failure")[0] == 1.0
    # "failure_timeout": a time-out is a failure too.
    assert target(TIMEOUT, reward_on="failure_timeout", failure_value="once") == (
        pytest.approx(-0.1),
        0.0,
    )
    with pytest.raises(ParamError, match=r"reward_on='sometimes' must be one of"):
        m2.Method2Config(reward_on="sometimes").validate()
    with pytest.raises(ParamError, match=r"failure_value='twice' must be one of"):
        m2.Method2Config(failure_value="twice").validate()


def test_the_experiments_camera_is_the_method2_sections_65_degrees_with_36_as_ablation():
    from experiments.common import base_parser
    from experiments.method2_common import add_common_args
    from sensorseg_jax.scenes import scene_with_fov

    parser = add_common_args(base_parser("fig13_incremental", ""), trials=10)
    assert parser.parse_args([]).fov == 65.0 and parser.parse_args(["--fov", "36"]).fov == 36.0
    wide, narrow = (scene_with_fov("paper", f)[1] for f in (65.0, 36.0))
    assert wide.camera.fov_deg == 65.0 and narrow.camera.fov_deg == 36.0
    assert float(wide.camera.focal_px) == pytest.approx(256.0 / np.tan(np.deg2rad(32.5)), rel=1e-5)
    # A ball 25 deg off the heading, 1 m ahead: in view at 65 deg, out of view at 36 deg.
    scene = make_scene("paper")
    key = jax.random.PRNGKey(0)
    seen = []
    for params in (wide, narrow):
        st = scene.reset(key, params)
        a = np.pi / 2 + np.deg2rad(
            25.0
        )  # robot at the centre facing the goal, ball 25 deg to its left
        w = st.world.replace(
            robot_xy=jnp.zeros(2),
            theta=jnp.float32(np.pi / 2),
            wheels=jnp.zeros(2),
            ball_xy=jnp.array([np.cos(a), np.sin(a)], jnp.float32),
            ball_vel=jnp.zeros(2),
        )
        st = scene.step(st.replace(world=w), 0, params)
        st = scene.step(st, 0, params)  # one tick of image delay
        seen.append(bool(st.obs.visible[0]))
    assert seen == [True, False]


def test_tie_break_reading_random_or_first():
    q = jnp.array([-0.3, 0.0, 0.0, -0.1, 0.0])
    mask = jnp.array([True, True, True, True, False])
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    first = {int(m2.epsilon_greedy(q, mask, k, 0.0, "first")) for k in keys}
    rand = {int(m2.epsilon_greedy(q, mask, k, 0.0, "random")) for k in keys}
    assert first == {1}  # the lowest index among the equal best
    assert rand == {1, 2}  # either of the equal best, never a worse or masked one
    with pytest.raises(ParamError, match=r"tie_break='last' must be one of"):
        m2.Method2Config(tie_break="last").validate()


def test_q_init_reading_and_eq4_for_a_state_without_representatives():
    cfg = m2.Method2Config(gamma=0.9, q_init="otherwise").validate()
    assert float(m2.initial_q(cfg)) == pytest.approx(-1.0)  # -0.1 / (1 - 0.9)
    assert float(m2.initial_q(cfg.replace(q_init="zero"))) == 0.0
    L = m2.init_learner(cfg.replace(region_capacity=4, data_capacity=16), 5, 8)
    np.testing.assert_allclose(np.asarray(L.Q), -1.0)
    # Eq. (4): old state 0 splits into new states 0 and 1; new state 2 has no representatives.
    T = jnp.zeros((3, 3)).at[0, 0].set(2.0).at[0, 1].set(1.0)
    Q = jnp.arange(3 * 5, dtype=jnp.float32).reshape(3, 5)
    Qn = np.asarray(m2.reuse_q(Q, T, -1.0))
    np.testing.assert_allclose(Qn[0, 3:], Q[0, 3:])
    np.testing.assert_allclose(Qn[1, 3:], Q[0, 3:])
    np.testing.assert_allclose(Qn[2], -1.0)
    # With "otherwise" a step of -0.1 to a state still at the initial value leaves Q there:
    # the initial value is the fixed point of "-0.1 for ever" (an untried action is not optimistic).
    q0 = float(m2.initial_q(cfg))
    assert -0.1 + cfg.gamma * q0 == pytest.approx(q0)
    with pytest.raises(ParamError, match=r"q_init='optimistic' must be one of"):
        m2.Method2Config(q_init="optimistic").validate()


@pytest.mark.slow
def test_reference_smoke_scores_the_frozen_partition_and_the_grid_with_method2s_budget(tmp_path):
    out = tmp_path / "ref"
    subprocess.run(
        [sys.executable, "-m", "experiments.method2_reference", "--smoke", "--out", str(out)],
        cwd=ROOT,
        check=True,
        timeout=300,
        capture_output=True,
    )
    res = json.loads((out / "results.json").read_text())
    (row,) = res["rows"]
    chunk = (
        16 * 250
    )  # the tabular learners' ticks per chunk: the budget is method 2's, in whole chunks
    for name in ("method2_partition", "hand_grid"):
        assert row[name]["budget_ticks"] == max(chunk, row["method2_search_ticks"] // chunk * chunk)
        assert len(row[name]["val_curve"]) >= 1
    assert row["method2_partition"]["num_states"] == row["method2"]["num_states"]
    for name in ("method2", "method2_partition", "method2_partition_long", "hand_grid"):
        assert 0.0 <= row[name]["success_rate"] <= 1.0
    assert res["fov_deg"] == 65.0 and (out / "reference.md").exists()
