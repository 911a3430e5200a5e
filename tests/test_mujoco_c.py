"""The `mujoco_c` scene: C MuJoCo under the MJX scene's interface.

Parity (C MuJoCo vs MJX, same MJCF, same start states and primitives, after 30 ticks
= 0.99 s, kicks, a push and a post bounce included): robot position within 2 mm and
heading within 0.01 rad everywhere; ball position within 2 cm after the kicks and the
bounce, within 10 cm after pushing the ball through a turn. Measured: robot <= 0.09 mm
and 3e-4 rad; ball 0.8 / 1.5 mm after the two kicks (~1.4 m/s), 0.01 mm after the post,
42 mm after the push-and-turn (float64 C vs float32 MJX, and a cold solver start per tick
on C). That last case is sensitive in itself: on C alone, moving the ball's start by
0.1 mm moves its end by 21 mm (1 um: 3 mm), so engine differences there are of the
size of the model's own sensitivity.

MJX compiles slowly on a CPU (~45 s), so only the parity test builds it (slow); the
other tests use C MuJoCo alone and one jitted function each.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes import make_scene, scene_names
from sensorseg_jax.scenes.base import GOAL, RUNNING
from sensorseg_jax.scenes.mjcf import build_mjcf
from sensorseg_jax.scenes.mujoco_c import default_threads
from tests.engine_checks import check_the_harness_runs

TICKS = 30
ROBOT_TOL, YAW_TOL, BALL_TOL, PUSH_TOL = 0.002, 0.01, 0.02, 0.10
PUSH = 12  # the push-and-turn case below


def _angle(a):
    return np.abs((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


@pytest.fixture(scope="module")
def scene():
    return make_scene("mujoco_c")


@pytest.fixture(scope="module")
def run(scene):
    """Jitted: batched states, [ticks, B] primitives -> final states and per-tick states."""
    p = scene.default_params()
    return jax.jit(
        lambda s, prims: jax.lax.scan(lambda s, a: (scene.step_batch(s, a, p), s), s, prims)
    )


# --- knobs and errors ----------------------------------------------------------------
def test_registered_with_a_threads_knob(scene):
    assert "mujoco_c" in scene_names()
    assert scene.threads == default_threads()
    assert make_scene("mujoco_c", threads=1).threads == 1
    assert scene.num_primitives == 8 and scene.obs_dim == 5


@pytest.mark.parametrize("threads", [0, -2, 1.5, "2", True])
def test_bad_thread_count_is_a_clear_error(threads):
    with pytest.raises(ParamError, match=r"threads=.* must be an int >= 1"):
        make_scene("mujoco_c", threads=threads)


def test_a_model_that_fails_to_load_is_a_clear_error(tmp_path):
    broken = build_mjcf().replace('type="sphere"', 'type="sphre"', 1)
    with pytest.raises(
        ParamError, match=r"could not load the MJCF text: XML Error: invalid keyword: 'sphre'"
    ):
        make_scene("mujoco_c", mjcf=broken)
    with pytest.raises(ParamError, match="could not load the MJCF file .*missing.xml"):
        make_scene("mujoco_c", mjcf=tmp_path / "missing.xml")
    with pytest.raises(ParamError, match="lacks the soccer scene's robot_x"):
        make_scene("mujoco_c", mjcf="<mujoco><worldbody/></mujoco>")


def test_an_edited_mjcf_file_runs(scene, tmp_path):
    """The `mjcf` knob: the scene's own MJCF from a file steps exactly as the built one."""
    path = tmp_path / "soccer.xml"
    path.write_text(build_mjcf(scene.default_params()))
    edited = make_scene("mujoco_c", mjcf=path, threads=1)
    p = scene.default_params()
    data = scene.world_at(jnp.zeros(2), 0.3, jnp.array([0.3, 0.0])).data
    tick = [
        jax.jit(lambda d: sc.physics_tick(d, jnp.array([0.0, p.max_speed]), p))
        for sc in (scene, edited)
    ]
    a, b = (np.asarray(f(data).qpos) for f in tick)
    assert np.array_equal(a, b) and not np.array_equal(a, data.qpos)


# --- batching --------------------------------------------------------------------------
def test_a_batch_of_1_and_of_4096_give_the_same_per_env_results(scene, run):
    p = scene.default_params()
    num, ticks = 4096, 6
    starts = jax.jit(lambda k: scene.reset_batch(k, p, num))(jax.random.PRNGKey(3))
    prims = jax.random.randint(jax.random.PRNGKey(4), (ticks, num), 0, scene.num_primitives)
    scene.stats.update(calls=0)
    big, _ = run(starts, prims)
    assert scene.stats["calls"] == ticks  # one boundary crossing per tick for all 4096 envs
    moved = np.linalg.norm(np.asarray(big.world.data.qpos - starts.world.data.qpos), axis=-1)
    assert np.all(moved > 1e-3)  # every env really stepped
    for i in (0, 1, 2047, 4095):
        one, _ = run(jax.tree.map(lambda a: a[i : i + 1], starts), prims[:, i : i + 1])
        for got, want in zip(jax.tree.leaves(one), jax.tree.leaves(big)):
            assert np.array_equal(np.asarray(got[0]), np.asarray(want[i])), i
    # And unbatched (no vmap at all): the callback sees one env without batch axes.
    single = jax.jit(lambda s, a: scene.step(s, a, p))
    s = jax.tree.map(lambda a: a[7], starts)
    for t in range(ticks):
        s = single(s, prims[t, 7])
    assert np.array_equal(np.asarray(s.world.data.qpos), np.asarray(big.world.data.qpos[7]))


def test_physics_params_follow_step_per_env(scene):
    """Tunable physics (here tyre friction) may differ per env in one batch, as on MJX."""
    p = scene.default_params()
    prims = jnp.tile(jnp.array([[6], [7]], jnp.int32), (6, 2))  # spin left, right, ...: 12 ticks
    start = jax.vmap(lambda _: scene.state_at(jnp.zeros(2), 0.0, jnp.array([1.35, -1.35]), p))(
        jnp.zeros(2)
    )

    def step(s, a, mu):
        return scene.step(s, a, p.replace(physics=p.physics.replace(wheel_friction=mu)))

    run = jax.jit(
        lambda s, prims, mu: (
            jax.lax.scan(lambda s, a: (jax.vmap(step)(s, a, mu), None), s, prims)[0].world.data.qpos
        )
    )
    grip = p.physics.wheel_friction
    q_grip = np.asarray(run(start, prims, jnp.array([grip, grip])))
    q_mixed = np.asarray(run(start, prims, jnp.array([grip, 0.6])))  # the stand-in's tyres
    assert np.array_equal(q_grip[0], q_grip[1]) and np.array_equal(q_mixed[0], q_grip[0])
    yaw = scene.index.robot_qpos + 3
    slip = _angle(q_mixed[1, yaw] - q_grip[1, yaw])
    assert slip > 0.03, slip  # low friction: the wheels slip (measured 0.086 rad)


# --- parity with MJX (slow: MJX compiles for ~45 s) ------------------------------------
FAR = (1.35, -1.35)


def _parity_cases():
    rng = np.random.default_rng(0)
    cases = [((0.0, 0.0), 0.0, FAR, (0, 0), np.full(TICKS, a)) for a in range(8)] + [
        ((0.0, 0.0), 0.0, FAR, (0, 0), rng.integers(0, 8, TICKS)),
        ((0.0, 0.0), 0.0, FAR, (0, 0), np.repeat(rng.integers(0, 8, TICKS // 5), 5)),
        ((0.0, -1.0), np.pi / 2, (0.0, -0.5), (0, 0), np.full(TICKS, 0)),  # 10: kick
        ((0.0, -1.0), np.pi / 2, (0.1, -0.5), (0, 0), np.full(TICKS, 0)),  # 11: glancing kick
        (
            (0.0, -1.0),
            np.pi / 2,
            (0.0, -0.7),
            (0, 0),
            np.repeat([0, 2, 0], TICKS // 3),
        ),  # 12: push, turn
        ((-1.0, 0.0), 0.0, (0.47, 1.25), (0.0, 2.0), np.full(TICKS, 7)),  # 13: ball hits a post
    ]
    cols = list(zip(*cases))
    return [jnp.asarray(np.array(c), jnp.float32) for c in cols[:4]], jnp.asarray(
        np.stack(cols[4]).T
    )


@pytest.fixture(scope="module")
def parity(scene):
    args, prims = _parity_cases()
    out = {}
    for sc in (scene, make_scene("mjx")):
        p = sc.default_params()

        def run(prims):
            s0 = jax.vmap(lambda r, th, b, v: sc.state_at(r, th, b, p, ball_vel=v))(*args)
            cmds = sc.wheel_table[prims] * p.max_speed

            def body(d, c):
                d = jax.vmap(lambda dd, cc: sc.physics_tick(dd, cc, p))(d, c)
                return d, (d.qpos, d.qvel)

            return s0.world.data.qpos, jax.lax.scan(body, s0.world.data, cmds)[1]

        out[sc.name] = jax.tree.map(np.asarray, jax.jit(run)(prims))
    return out, scene.index


@pytest.mark.slow
def test_c_mujoco_and_mjx_agree_after_one_second_contacts_included(parity):
    out, idx = parity
    (q0_c, (q_c, v_c)), (q0_m, (q_m, v_m)) = out["mujoco_c"], out["mjx"]
    assert np.array_equal(q0_c, q0_m)  # the same start states
    r, b = idx.robot_qpos, idx.ball_qpos
    robot = np.linalg.norm(q_c[-1, :, r : r + 2] - q_m[-1, :, r : r + 2], axis=-1)
    yaw = _angle(q_c[-1, :, r + 3] - q_m[-1, :, r + 3])
    ball = np.linalg.norm(q_c[-1, :, b : b + 2] - q_m[-1, :, b : b + 2], axis=-1)
    assert robot.max() < ROBOT_TOL and yaw.max() < YAW_TOL, (robot, yaw)
    assert np.delete(ball, PUSH).max() < BALL_TOL and ball[PUSH] < PUSH_TOL, ball
    # The test can fail: the robot really moved, the ball was really kicked and bounced.
    assert np.linalg.norm(q_m[-1, 0, r : r + 2] - q0_m[0, r : r + 2]) > 0.9
    kicked = np.linalg.norm(q_m[-1, 10:13, b : b + 2] - q0_m[10:13, b : b + 2], axis=-1)
    assert np.all(kicked > 0.5), kicked
    for v in (v_c, v_m):  # the ball rolls at the post (+y) and comes back (-y)
        vy = v[:, 13, idx.ball_dof + 1]
        assert vy[0] > 1.0 and vy.min() < -0.2, vy


# --- the pipeline runs on it -----------------------------------------------------------
def test_random_rollouts_cross_the_boundary_once_per_tick(scene):
    from sensorseg_jax.rollouts import random_rollouts

    p = scene.default_params()
    run = jax.jit(lambda k: random_rollouts(scene, p, k, 64, 5))
    run(jax.random.PRNGKey(0))
    scene.stats.update(calls=0, env_ticks=0)
    result, _, keep = run(jax.random.PRNGKey(1))
    ticks = np.asarray(result.ticks)
    assert np.all(ticks[np.asarray(keep)] >= 1) and np.all(ticks <= 5)
    assert np.all(np.asarray(result.start_obs.visible))
    assert scene.stats["calls"] == ticks.max()  # the batched while loop: once per tick
    assert scene.stats["env_ticks"] == ticks.sum()  # ended envs were not stepped


def test_make_starts_and_evaluate_run_on_it(scene):
    assert check_the_harness_runs(scene, 16)["failures"]["timeout"] >= 1


def test_a_goal_is_scored_and_the_state_stays_put(scene, run):
    p = scene.default_params()
    s = scene.state_at(jnp.zeros(2), 0.0, jnp.array([0.0, 1.35]), p, ball_vel=(0.0, 2.0))
    states = jax.tree.map(lambda a: a[None], s)
    final, trace = run(states, jnp.full((6, 1), 6, jnp.int32))  # the shapes the batch test compiled
    events = np.asarray(trace.event[:, 0])
    assert int(final.event[0]) == GOAL and events[0] == RUNNING and np.any(events == GOAL)
    k = int(np.argmax(events == GOAL))
    assert np.array_equal(
        np.asarray(trace.world.data.qpos[k:, 0]),
        np.broadcast_to(np.asarray(final.world.data.qpos[0]), trace.world.data.qpos[k:, 0].shape),
    )
