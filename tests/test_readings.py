"""Each open reading (docs/readings.md) switches what it documents, and nothing else."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import table1 as T1
from sensorseg_jax.learning.policy import EpsilonPolicy, RepeatPrimitive
from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.methods.method1 import Method1Config, Method1Policy
from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes import make_scene
from sensorseg_jax.sensing.obs import Obs


def _two_states():
    """A 1-D state map: stage 1 around x = 0 (primitive 0), stage 2 around x = 10 (primitive 1),
    stage 2 around x = 20 (primitive 2)."""
    ells = E.empty(3, 1)
    ells = ells.replace(
        mean=jnp.array([[0.0], [10.0], [20.0]]),
        active=jnp.ones(3, bool),
        rank=jnp.array([1, 2, 2], jnp.int32),
    )
    return ells


def _policy(switch_on, lost_switch=True):
    # per-slot / per-code run lengths (the `overrun` reading, off here), where the policy has them
    runs = {
        name: jnp.full(n, 100, jnp.int32)
        for name, n in (("slot_ticks", 3), ("lost_ticks", 9))
        if name in {f.name for f in dataclasses.fields(Method1Policy)}
    }
    return Method1Policy(
        ells=_two_states(),
        actions=jnp.array([0, 1, 2], jnp.int32),
        lost_actions=jnp.arange(9, dtype=jnp.int32) % 8,
        action_ticks=jnp.int32(100),
        switch_on=switch_on,
        lost_switch=lost_switch,
        **runs,
    )


def _obs(x, visible=(True, True), side=(1, 1)):
    return Obs(
        x=jnp.array([x], jnp.float32), visible=jnp.array(visible), side=jnp.array(side, jnp.int32)
    )


def _run(policy, observations):
    carry = policy.init(observations[0])
    out = []
    for o in observations:
        p, carry = policy.act(carry, o, jax.random.PRNGKey(0))
        out.append(int(p))
    return out


def test_lower_stage_rule_keeps_the_action_across_states_of_the_same_stage():
    """From the stage-2 state at 10 the action goes on through the other stage-2 state (20)
    and ends only in stage 1 (0); `state_change` switches at 20 already."""
    path = [_obs(10.0), _obs(20.0), _obs(20.0), _obs(0.0)]
    assert _run(_policy("lower_stage"), path) == [1, 1, 1, 0]
    assert _run(_policy("state_change"), path) == [1, 2, 2, 0]


def test_lost_switch_redecides_when_the_lost_code_changes():
    lost_right = _obs(0.0, visible=(False, True), side=(1, 1))
    lost_left = _obs(0.0, visible=(False, True), side=(-1, 1))
    path = [_obs(10.0), lost_right, lost_left]
    on, off = _run(_policy("lower_stage", True), path), _run(_policy("lower_stage", False), path)
    assert off == [1, 1, 1]  # the held action goes on without a view
    assert on[0] == 1 and on[1] == 2 and on[2] == 1  # lost codes 2 (ball lost right) and 1 (left)


def test_the_decision_rule_is_a_validated_config_field():
    assert Method1Config().switch_on == "lower_stage" and Method1Config().lost_switch
    with pytest.raises(ParamError, match="switch_on"):
        Method1Config(switch_on="sometimes").validate()


def test_epsilon_policy_takes_random_primitives_at_the_given_rate():
    base = RepeatPrimitive(primitive=3)
    obs = _obs(0.0)
    keys = jax.random.split(jax.random.PRNGKey(1), 4000)
    for eps in (0.0, 0.3):
        pol = EpsilonPolicy(base=base, epsilon=jnp.float32(eps), num_primitives=8)
        prims = np.asarray(jax.vmap(lambda k: pol.act((), obs, k)[0])(keys))
        off = np.mean(prims != 3)
        assert abs(off - eps * 7 / 8) < 0.03, (eps, off)  # a random pick is 3 one time in 8


def test_world_readings_override_only_what_they_name():
    scene = make_scene("paper")
    p = scene.default_params()
    assert T1.WorldReadings().apply(p) is p
    q = T1.WorldReadings(walls=not p.walls, ball_decay_period=0.5, trial_ticks=123).apply(p)
    assert (q.walls, q.ball_decay_period, q.trial_ticks) == (not p.walls, 0.5, 123)
    assert (
        q.replace(walls=p.walls, ball_decay_period=p.ball_decay_period, trial_ticks=p.trial_ticks)
        == p
    )


def test_the_trial_time_limit_ends_a_trial_as_a_timeout():
    from sensorseg_jax.learning import evaluation as ev

    scene = make_scene("paper")
    p = T1.WorldReadings(trial_ticks=40).apply(scene.default_params())
    starts = ev.make_starts(scene, p, 64, 0)
    final = ev.run_trials(
        scene, p, starts, RepeatPrimitive(primitive=scene.primitive_names.index("spin_left"))
    )
    assert int(np.max(np.asarray(final.t))) <= 40
    assert np.all(np.asarray(final.event)[np.asarray(final.t) == 40] == 4)  # TIMEOUT


def test_mjcf_scenes_refuse_walls():
    from sensorseg_jax.scenes.mjcf import MjxSceneParams

    assert not MjxSceneParams().walls
    with pytest.raises(ParamError, match="walls"):
        MjxSceneParams().replace(walls=True).validate()


@pytest.mark.parametrize("keep", ["best", "last"])
def test_the_baseline_returns_its_best_validation_table_or_its_last(keep):
    from sensorseg_jax.learning import qlearning as QL
    from sensorseg_jax.params import GridParams

    scene = make_scene("gridworld")
    p = GridParams(size=12.0, goal_radius=3.0)  # goals within a few moves: Q changes every chunk
    cfg = QL.QConfig(
        num_envs=64,
        chunk_ticks=10,
        pool_size=128,
        budget_ticks=64 * 10 * 3,
        eval_every_ticks=64 * 10,
        patience=5,
        keep=keep,
    )
    rates, seen = iter([0.3, 0.1, 0.2]), []

    def validate(q):
        seen.append(np.asarray(q))
        return next(rates)

    cell = lambda o: (
        jnp.clip(o.x[0], 0, 11).astype(jnp.int32) * 12  # noqa: E731
        + jnp.clip(o.x[1], 0, 11).astype(jnp.int32)
    )
    q, log = QL.train(
        scene, p, cell, 144, lambda q: q, cfg, jax.random.PRNGKey(0), validate, progress=False
    )
    assert len(seen) == 3 and not np.array_equal(seen[0], seen[-1])
    np.testing.assert_array_equal(np.asarray(q), seen[0] if keep == "best" else seen[-1])
    assert log["kept_val_success_rate"] == (0.3 if keep == "best" else 0.2)


# ---- the documented defaults: docs/readings.md's table against the code ----

DOC = Path(__file__).resolve().parents[1] / "docs" / "readings.md"
# the words of the table's default column that are not literals
WORDS = {"open field": False, "walls": True}


def documented_defaults() -> dict[str, object]:
    """{"Class.field": default} from the table of docs/readings.md (its `param` and `default`
    columns: `Class.field` or `Class.field`, `field`; values `x`, `field=x`, numbers or words)."""
    lines = DOC.read_text().splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("| reading | param |"))
    cols = [c.strip() for c in lines[head].strip("|").split("|")]
    out = {}
    for line in lines[head + 2 :]:
        if not line.startswith("|"):
            break
        cells = dict(zip(cols, (c.strip() for c in line.strip().strip("|").split("|"))))
        names = re.findall(r"`([^`]+)`", cells["param"])
        cls = names[0].split(".")[0]
        fields = [n if "." in n else f"{cls}.{n}" for n in names]
        values = [v.strip().strip("`") for v in cells["default"].split(",")]
        assert len(values) == len(fields), line
        for name, value in zip(fields, values):
            value = value.split("=", 1)[1] if "=" in value else value
            if value in WORDS:
                value = WORDS[value]
            elif value in ("True", "False"):
                value = value == "True"
            elif re.fullmatch(r"-?\d+", value):
                value = int(value)
            elif re.fullmatch(r"-?\d*\.\d+", value):
                value = float(value)
            out[name] = value
    return out


def test_the_documented_defaults_are_the_codes_defaults():
    """Every default in docs/readings.md's table is the default of its param, both where the
    param is defined and where Table 1 takes it from: a change of default fails here until the
    doc says so."""
    from sensorseg_jax.learning.qlearning import QConfig
    from sensorseg_jax.params import SoccerParams

    doc = documented_defaults()
    assert set(doc) == {
        "SoccerParams.ball_decay_period",
        "SoccerParams.walls",
        "SoccerParams.trial_ticks",
        "Method1Config.switch_on",
        "Method1Config.lost_switch",
        "QConfig.keep",
        "Table1Config.eval_epsilon",
    }, sorted(doc)
    table1 = T1.Table1Config()
    defined = {
        "SoccerParams": SoccerParams(),
        "Method1Config": Method1Config(),
        "QConfig": QConfig(),
    }
    used = {
        "SoccerParams": table1.world.apply(make_scene(table1.scene).default_params()),
        "Method1Config": table1.proposed,
        "QConfig": table1.previous_work,
        "Table1Config": table1,
    }
    fields = {f.name: f.default for f in dataclasses.fields(T1.Table1Config)}
    for name, want in doc.items():
        cls, field = name.split(".")
        got_defined = fields[field] if cls == "Table1Config" else getattr(defined[cls], field)
        for where, got in (("defined", got_defined), ("Table 1", getattr(used[cls], field))):
            got = got.item() if hasattr(got, "item") else got
            if isinstance(want, bool) or isinstance(want, str):
                assert type(got) is type(want) and got == want, (name, where, got, want)
            else:
                assert not isinstance(got, bool) and got == pytest.approx(want), (
                    name,
                    where,
                    got,
                    want,
                )
