"""The MJX soccer scene: geometry, parity with the paper scene, events, observation, stand-in.

MJX compiles slowly on a CPU (~40 s for a tick), so one jitted rollout over a small
batch of hand-made starts is built once for the module and every slow test reads it.
The cheap tests use C MuJoCo on the same MJCF, or the observation code alone.

Parity (paper scene vs MJX, same primitives, nothing touching, after 30 ticks = 0.99 s):
the robot's position within 1.5 cm and heading within 0.03 rad (1.7 deg); measured
5 mm / 0.004 rad for the 8 primitives held, 3.4 mm / 0.007 rad for random sequences.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes import make_scene, scene_names
from sensorseg_jax.scenes.base import BALL_OUT, GOAL, ROBOT_OUT, RUNNING, TIMEOUT
from sensorseg_jax.scenes.mjcf import (
    CAMERA_NAME,
    MjxParams,
    MjxSceneParams,
    ModelIndex,
    build_model,
    fovy_deg,
    wheel_targets,
)
from sensorseg_jax.scenes.paper import wheel_commands
from sensorseg_jax.sensing.camera import project_scene
from tests.engine_checks import check_the_harness_runs

TICKS = 30
POS_TOL, YAW_TOL = 0.015, 0.03


def _angle(a):
    return np.abs((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


# --- cheap checks --------------------------------------------------------------------
def test_registered_and_params_validate():
    assert "mjx" in scene_names()
    p = MjxSceneParams()
    assert p.validate() is p
    assert MjxSceneParams(physics=MjxParams.standin()).validate().physics.image_scale == 0.25
    with pytest.raises(ParamError, match="physics.wheel_friction"):
        MjxSceneParams(physics=MjxParams(wheel_friction=-1.0)).validate()
    with pytest.raises(ParamError, match="physics.substeps"):
        MjxSceneParams(physics=MjxParams(substeps=0)).validate()
    with pytest.raises(ParamError, match="ball_com_offset"):
        MjxSceneParams(physics=MjxParams(ball_com_offset=0.05)).validate()
    with pytest.raises(ParamError, match="goal_width"):  # SoccerParams' own checks still run
        MjxSceneParams(goal_width=5.0).validate()


def test_mjcf_has_the_paper_geometry_and_camera():
    p = MjxSceneParams()
    m = build_model(p)

    def geom(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

    assert np.isclose(2 * m.geom_size[geom("goal_board"), 0], 0.9)
    assert np.isclose(2 * m.geom_size[geom("goal_board"), 2], 0.23)
    assert np.isclose(m.geom_pos[geom("goal_board"), 1] - m.geom_size[geom("goal_board"), 1], 1.5)
    assert np.isclose(m.geom_size[geom("ball"), 0], 0.045)
    assert np.allclose(2 * m.geom_size[geom("chassis"), :2], (0.45, 0.31))
    assert np.allclose(m.mat_rgba[m.geom_matid[geom("ball")], :3], (1, 0, 0))  # red ball
    assert np.allclose(m.mat_rgba[m.geom_matid[geom("goal_board")], :3], (0, 0, 1))  # blue goal
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
    assert np.allclose(m.cam_pos[cam], (0, 0, p.camera.height))
    # fovy on a 512 x 480 image gives the paper's 36 deg horizontally: f = 256 / tan(18 deg).
    f = 240.0 / np.tan(np.deg2rad(0.5 * m.cam_fovy[cam]))
    assert np.isclose(f, 256.0 / np.tan(np.deg2rad(18.0)), rtol=1e-5)
    assert np.isclose(m.cam_fovy[cam], fovy_deg(p.camera))
    # Only the contacts that matter, as explicit pairs.
    assert m.npair == 6 and np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    assert m.nu == 2  # two driven wheels


def test_small_cpu_linalg_matches_numpy_and_leaves_no_lapack_calls():
    """MJX's Cholesky solves run as plain XLA ops (jaxlib 0.10's LAPACK path can deadlock)."""
    import itertools
    import re

    from jax import lax

    import sensorseg_jax.scenes.mjx_scene  # noqa: F401  (installs the lowering)
    from sensorseg_jax.scenes import cpu_linalg

    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 12, 12)).astype(np.float32)
    spd = a @ np.swapaxes(a, -1, -2) + 12 * np.eye(12, dtype=np.float32)
    low = jax.jit(lambda x: jnp.linalg.cholesky(x))
    assert np.allclose(low(spd), np.linalg.cholesky(spd.astype(np.float64)), atol=1e-5)
    from tests.test_linalg import OLD_JAXLIB  # jaxlib < 0.11, read independently of the package

    assert cpu_linalg._installed is OLD_JAXLIB
    if OLD_JAXLIB:
        text = low.lower(spd).compile().as_text()
        assert not re.findall(r'custom_call_target="[^"]*potrf', text)
    tri = np.tril(a) + 6 * np.eye(12, dtype=np.float32)
    for left, lower, trans, unit in itertools.product([True, False], repeat=4):
        m = tri if lower else np.swapaxes(tri, -1, -2)
        b = rng.normal(size=(5, 12, 3) if left else (5, 3, 12)).astype(np.float32)
        x = lax.linalg.triangular_solve(
            m, b, left_side=left, lower=lower, transpose_a=trans, unit_diagonal=unit
        )
        eye = np.eye(12, dtype=np.float32)
        eff = np.tril(m) if lower else np.triu(m)  # only the named triangle is read
        if unit:
            eff = eff * (1 - eye) + eye
        op = np.swapaxes(eff, -1, -2) if trans else eff
        recon = op @ np.asarray(x) if left else np.asarray(x) @ op
        assert np.allclose(recon, b, atol=1e-3), (left, lower, trans, unit)


def test_wheel_targets_keep_the_paper_kinematics():
    p = MjxSceneParams()
    cmd = np.array(wheel_commands("pws8")) * p.max_speed
    left, right = wheel_targets(cmd, p)
    track = p.robot_width - 2 * p.physics.wheel_radius
    assert np.allclose(0.5 * (left + right), cmd.mean(1))
    assert np.allclose((right - left) / track, (cmd[:, 1] - cmd[:, 0]) / p.wheel_base)
    assert np.all(np.abs(np.stack([left, right])) <= p.max_speed + 1e-6)


def test_standin_observation_is_the_reduced_noisy_image():
    ideal, standin = make_scene("mjx"), make_scene("mjx", standin=True)
    assert np.allclose(np.array(standin.feature_ranges)[:4], np.array(ideal.feature_ranges)[:4] / 4)
    pi, ps = ideal.default_params(), standin.default_params()
    pose = ideal.poses(ideal.world_at((0.1, -0.4), 1.5, (0.2, 0.3)))
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    x_ideal = ideal.observe(pose, None, keys[0], pi).x
    xs = jax.vmap(lambda k: standin.observe(pose, None, k, ps).x)(keys)
    assert np.all(np.asarray(xs[:, :4]) == np.round(np.asarray(xs[:, :4])))  # whole pixels
    mean = np.asarray(xs.mean(0))
    assert np.allclose(mean[:4], np.asarray(x_ideal[:4]) / 4, atol=0.3)  # features / 4
    assert np.all(np.asarray(xs.std(0))[:4] > 0.5)  # noisy
    assert np.isclose(mean[4], x_ideal[4], atol=0.05)  # x5 is a ratio


def _c_rollout(params, primitives, robot=(0.0, 0.0), ball=(1.35, -1.35)):
    """Robot pose after each tick on C MuJoCo (same MJCF), from rest."""
    m = build_model(params)
    i, d = ModelIndex.of(m), mujoco.MjData(m)
    scene_rest = make_scene("mjx", params=params)._rest_qpos
    d.qpos[:] = scene_rest
    d.qpos[i.robot_qpos : i.robot_qpos + 2] = robot
    d.qpos[i.ball_qpos : i.ball_qpos + 2] = ball
    table = np.array(wheel_commands(params.primitive_set)) * params.max_speed
    out = []
    for a in primitives:
        left, right = wheel_targets(table[a], params)
        d.ctrl[:] = (left, right)
        for _ in range(params.physics.substeps):
            mujoco.mj_step(m, d)
        out.append(d.qpos[i.robot_qpos : i.robot_qpos + 4].copy())
    return np.array(out)


def test_standin_wheels_slip_where_the_ideal_ones_grip():
    """Finite tyre friction: frequent command changes (up to 22 m/s^2 asked) make wheels slip."""
    paper = make_scene("paper")
    p = paper.default_params()
    rng = np.random.default_rng(0)
    for prims in (rng.integers(0, 8, TICKS), np.repeat(rng.integers(0, 8, TICKS // 3), 3)):
        s = paper.state_at(jnp.zeros(2), 0.0, jnp.array([1.35, -1.35]), p)
        for a in prims:
            s = paper.step(s, int(a), p)
        errs = []
        for physics in (MjxParams(), MjxParams.standin()):
            pose = _c_rollout(MjxSceneParams(physics=physics), prims)[-1]
            # Position error plus the heading error seen at the robot's front edge.
            errs.append(
                np.linalg.norm(pose[:2] - np.asarray(s.world.robot_xy))
                + 0.5 * p.robot_length * _angle(pose[3] - s.world.theta)
            )
        ideal, slip = errs
        assert ideal < POS_TOL and slip > max(5 * ideal, 0.02), (ideal, slip)


def test_kick_is_nearly_elastic_and_keeps_the_ball_down():
    """Ball at rest hit by the robot driving at it: the peak ball speed over the robot's.

    Elastic off a heavy robot: 2; inelastic: 1. MuJoCo's soft contact at an 8 ms step
    gives 1.6-2.5 depending on the impact speed (measured 1.63, 1.88, 2.45 below).
    """
    p = MjxSceneParams()
    m = build_model(p)
    i = ModelIndex.of(m)
    for robot_y, ball_y in ((-1.0, 0.0), (-0.6, 0.0), (-1.0, 0.3)):
        d = mujoco.MjData(m)
        d.qpos[i.robot_qpos : i.robot_qpos + 2] = (0.0, robot_y)
        d.qpos[i.robot_qpos + 3] = np.pi / 2
        d.qpos[i.ball_qpos + 1] = ball_y
        for _ in range(50):
            mujoco.mj_step(m, d)
        d.ctrl[:] = p.max_speed
        robot_v, peak, top = None, 0.0, 0.0
        for _ in range(400):
            mujoco.mj_step(m, d)
            if robot_v is None and d.qvel[i.ball_dof + 1] > 0.05:
                robot_v = d.qvel[i.robot_dof + 1]
            peak, top = max(peak, d.qvel[i.ball_dof + 1]), max(top, d.qpos[i.ball_qpos + 2])
        assert robot_v is not None and 1.5 < peak / robot_v < 2.6, peak / robot_v
        assert top < 0.02  # no hop


# --- the jitted MJX rollout (slow: compiled once for the module) ---------------------
# Hand-made starts: (robot xy, theta, ball xy, ball velocity, primitive sequence name).
FAR = (1.35, -1.35)
STARTS = [((0.0, 0.0), 0.0, FAR, (0, 0), f"hold{a}") for a in range(8)] + [
    ((0.0, 0.0), 0.0, FAR, (0, 0), "random0"),
    ((0.0, 0.0), 0.0, FAR, (0, 0), "random1"),
    ((0.0, 0.0), 0.0, (0.0, 1.3), (0.0, 2.0), "hold0"),  # 10: ball rolls into the goal
    ((-0.5, -0.5), 0.0, (1.3, 0.0), (2.0, 0.0), "hold6"),  # 11: ball rolls out at the side
    ((1.2, -0.8), 0.0, (-1.0, 1.0), (0, 0), "hold0"),  # 12: robot drives off the field
    ((0.0, -1.0), np.pi / 2, (0.0, 0.0), (0, 0), "hold0"),  # 13: robot kicks the ball
]


def _sequences():
    rng = np.random.default_rng(0)
    seqs = {f"hold{a}": np.full(TICKS, a) for a in range(8)}
    seqs["random0"] = rng.integers(0, 8, TICKS)  # a new primitive every tick
    seqs["random1"] = np.repeat(rng.integers(0, 8, TICKS // 5), 5)  # held for 5 ticks
    return np.stack([seqs[name] for *_, name in STARTS]).astype(np.int32)


@pytest.fixture(scope="module")
def runs():
    scene = make_scene("mjx")
    params = scene.default_params()
    prims = _sequences()
    args = [jnp.asarray(np.array(col), jnp.float32) for col in list(zip(*STARTS))[:4]]

    def start(r, th, b, v):
        return scene.state_at(r, th, b, params, ball_vel=v)

    @jax.jit
    def rollout(prims, params):
        s0 = jax.vmap(start)(*args)

        def body(s, a):
            s = scene.step_batch(s, a, params)
            return s, (scene.poses(s.world), s.obs, s.event, s.t, s.world.data.qvel)

        return jax.lax.scan(body, s0, prims.T)

    paper = make_scene("paper")
    pp = paper.default_params()

    @jax.jit
    def paper_rollout(prims):
        s0 = jax.vmap(lambda r, th, b: paper.state_at(r, th, b, pp))(*args[:3])
        return jax.lax.scan(lambda s, a: (paper.step_batch(s, a, pp), s.world), s0, prims.T)[0]

    final, trace = rollout(jnp.asarray(prims), params)
    short = rollout(jnp.asarray(prims), params.replace(trial_ticks=12))[0]
    return dict(
        scene=scene,
        params=params,
        final=final,
        trace=trace,
        short=short,
        paper=paper_rollout(jnp.asarray(prims)),
        start=jax.vmap(start)(*args),
    )


@pytest.mark.slow
def test_mjx_moves_the_robot_as_the_paper_scene_while_nothing_touches(runs):
    poses, paper = runs["trace"][0], runs["paper"].world
    envs = slice(0, 10)
    pos_err = np.linalg.norm(np.asarray(poses.robot_xy[-1, envs] - paper.robot_xy[envs]), axis=-1)
    yaw_err = _angle(poses.theta[-1, envs] - paper.theta[envs])
    assert np.all(runs["final"].event[envs] == RUNNING)
    assert pos_err.max() < POS_TOL and yaw_err.max() < YAW_TOL, (pos_err, yaw_err)
    # The test can fail: the primitives really moved the robot (up to ~1 m, ~4 rad).
    travel = np.linalg.norm(np.asarray(paper.robot_xy[envs]), axis=-1)
    assert travel.max() > 0.9 and _angle(paper.theta[6]) > 1.5


@pytest.mark.slow
def test_events_goal_ball_out_robot_out_timeout_and_absorbing(runs):
    final, (poses, _, events, ticks, _) = runs["final"], runs["trace"]
    assert int(final.event[10]) == GOAL
    assert int(final.event[11]) == BALL_OUT
    assert int(final.event[12]) == ROBOT_OUT
    for env in (10, 11, 12):  # terminal states are absorbing: nothing moves, the clock stops
        k = int(np.argmax(np.asarray(events[:, env]) != RUNNING))
        assert np.allclose(poses.robot_xy[k:, env], poses.robot_xy[k, env])
        assert np.allclose(poses.ball_xy[k:, env], poses.ball_xy[k, env])
        assert np.all(np.asarray(ticks[k:, env]) == k + 1)
    short = runs["short"]
    running = np.asarray(final.event) == RUNNING
    assert np.all(np.asarray(short.event)[running] == TIMEOUT)
    assert np.all(np.asarray(short.t)[running] == 12)


@pytest.mark.slow
def test_the_robot_kicks_the_ball_forward_on_mjx(runs):
    qvel, idx = np.asarray(runs["trace"][4][:, 13]), runs["scene"].index
    ball_v, robot_v = qvel[:, idx.ball_dof + 1], qvel[:, idx.robot_dof + 1]  # along +y
    hit = int(np.argmax(ball_v > 0.05))
    assert hit > 0 and robot_v[hit - 1] > 0.9
    # At the end of the kick's tick the ball outruns the robot (the peak is checked on
    # C MuJoCo substep by substep; MJX matches it to 4 digits) and stays on the floor.
    assert ball_v[hit : hit + 2].max() > 1.1 * robot_v[hit - 1], (
        ball_v[hit - 1 : hit + 3],
        robot_v[hit - 1],
    )
    ball_z = np.asarray(runs["final"].world.data.qpos[13, idx.ball_qpos + 2])
    assert abs(ball_z) < 0.02


@pytest.mark.slow
def test_observation_is_one_tick_late_with_lost_side_memory(runs):
    params = runs["params"]
    poses, obs = runs["trace"][0], runs["trace"][1]
    env = 6  # spinning left: ball and goal come and go
    view = jax.vmap(lambda r, th, b: project_scene(r, th, b, params))(
        poses.robot_xy[:-1, env], poses.theta[:-1, env], poses.ball_xy[:-1, env]
    )
    assert np.allclose(obs.x[1:, env], view.x, atol=1e-3)  # obs at t: the pose at t - 1
    assert np.array_equal(obs.visible[1:, env], view.visible)
    vis = np.asarray(obs.visible[:, env])
    assert vis.any() and (~vis).any()  # things were lost and found again
    side = np.asarray(obs.side[:, env])
    x = np.asarray(obs.x[:, env])
    for t in range(1, TICKS):
        for k, col in ((0, 1), (1, 3)):
            if vis[t, k]:
                assert side[t, k] == (-1 if x[t, col] < 0 else 1)
            else:
                assert side[t, k] == side[t - 1, k]  # remembered from the last sighting
    start = runs["start"]
    assert np.all(np.asarray(start.t) == 0) and np.all(np.asarray(start.event) == RUNNING)


@pytest.mark.slow
def test_random_rollouts_run_on_the_mjx_scene():
    from sensorseg_jax.rollouts import random_rollouts

    scene = make_scene("mjx")
    params = scene.default_params()
    result, prims, keep = jax.jit(lambda k: random_rollouts(scene, params, k, 6, 4))(
        jax.random.PRNGKey(0)
    )
    assert np.all(np.asarray(result.ticks) >= 1) and np.all(np.asarray(result.ticks) <= 4)
    assert np.all(np.asarray(result.start_obs.visible))


@pytest.mark.slow
def test_make_starts_and_evaluate_run_on_the_mjx_scene():
    check_the_harness_runs(make_scene("mjx"), 4)
