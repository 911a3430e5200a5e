"""The paper scene's dynamics: PWS kinematics, motor lag, ball decay and kick, events, delay, resets."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.scenes import make_scene
from sensorseg_jax.scenes.base import BALL_OUT, GOAL, ROBOT_OUT, RUNNING, TIMEOUT
from sensorseg_jax.scenes.paper import PaperScene, ball_robot_gap, heading_cos_sin, rotate_cos_sin
from sensorseg_jax.sensing.camera import project_scene

SCENE = PaperScene()
P = SCENE.default_params()
PRIM = {name: i for i, name in enumerate(SCENE.primitive_names)}
STEP = jax.jit(SCENE.step)


def _run(state, primitive, n, params=P):
    states = [state]
    for _ in range(n):
        states.append(STEP(states[-1], primitive, params))
    return states


def _settled(state, wheels):
    return state.replace(world=state.world.replace(wheels=jnp.asarray(wheels, jnp.float32)))


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


FAR_BALL = (1.2, -1.2)  # out of the robot's way in the tests below


def test_forward_runs_straight_at_max_speed_after_the_lag():
    theta = 0.7
    states = _run(SCENE.state_at([-0.9, -0.9], theta, FAR_BALL, P), PRIM["forward"], 40)
    xy = np.array([np.asarray(s.world.robot_xy) for s in states])
    th = np.array([float(s.world.theta) for s in states])
    np.testing.assert_allclose(th, theta, atol=1e-6)  # no turning
    step = np.diff(xy, axis=0)
    heading = np.arctan2(step[:, 1], step[:, 0])
    np.testing.assert_allclose(heading, theta, atol=1e-5)  # along the heading
    speed = np.hypot(step[:, 0], step[:, 1]) / P.tick
    np.testing.assert_allclose(speed[-10:], P.max_speed, rtol=1e-4)  # settled (30 ticks = 10 lags)
    assert speed[0] < 0.5 * P.max_speed  # the lag: the first tick is slow
    assert np.all(np.diff(speed) >= -1e-6)  # and the speed only grows
    # Backward is the mirror image in time.
    back = _run(
        _settled(SCENE.state_at([0.0, 0.0], theta, FAR_BALL, P), [-1.1, -1.1]), PRIM["backward"], 1
    )
    d = np.asarray(back[1].world.robot_xy)
    np.testing.assert_allclose(
        d, -P.max_speed * P.tick * np.array([np.cos(theta), np.sin(theta)]), rtol=1e-4
    )


def test_spin_turns_at_max_turn_rate_in_place():
    for name, sign in (("spin_left", 1.0), ("spin_right", -1.0)):
        states = _run(SCENE.state_at([0.1, -0.2], 0.3, FAR_BALL, P), PRIM[name], 40)
        th = np.array([float(s.world.theta) for s in states])
        rate = _wrap(np.diff(th)) / P.tick
        np.testing.assert_allclose(rate[-10:], sign * P.max_turn_rate, rtol=1e-4)
        assert abs(rate[0]) < 0.5 * P.max_turn_rate
        np.testing.assert_allclose(np.asarray(states[-1].world.robot_xy), [0.1, -0.2], atol=1e-6)
        assert np.all(np.abs(th) <= np.pi)  # heading stays wrapped


def test_one_wheel_primitive_pivots_about_the_stopped_wheel():
    """fwd_left: the left wheel stands still, so its contact point (W/2 to the left) is fixed."""
    half_w = 0.5 * float(P.wheel_base)
    state = _settled(SCENE.state_at([0.0, 0.0], 0.0, FAR_BALL, P), [0.0, P.max_speed])
    pivots = []
    for s in _run(state, PRIM["fwd_left"], 20):
        th = float(s.world.theta)
        pivots.append(np.asarray(s.world.robot_xy) + half_w * np.array([-np.sin(th), np.cos(th)]))
    np.testing.assert_allclose(np.array(pivots), np.tile(pivots[0], (21, 1)), atol=2e-4)
    assert float(_run(state, PRIM["fwd_left"], 1)[1].world.theta) > 0  # turning left


def test_motor_lag_is_first_order_with_time_constant_motor_lag():
    for lag in (0.1, 0.25):
        p = P.replace(motor_lag=lag)
        states = _run(SCENE.state_at([0.0, 0.0], 0.0, FAR_BALL, p), PRIM["fwd_right"], 8, p)
        n = np.arange(9)
        expected = P.max_speed * (1 - np.exp(-n * P.tick / lag))
        np.testing.assert_allclose(
            [float(s.world.wheels[0]) for s in states], expected, rtol=1e-5, atol=1e-6
        )
        np.testing.assert_allclose([float(s.world.wheels[1]) for s in states], 0.0, atol=1e-7)
    # Reversing the command: the wheel passes through zero after tau * ln 2.
    p = P
    state = _settled(SCENE.state_at([0.0, 0.0], 0.0, FAR_BALL, p), [P.max_speed, P.max_speed])
    states = _run(state, PRIM["backward"], 6)
    n = np.arange(7)
    expected = P.max_speed * (-1 + 2 * np.exp(-n * P.tick / P.motor_lag))
    np.testing.assert_allclose(
        [float(s.world.wheels[0]) for s in states], expected, rtol=1e-5, atol=1e-6
    )


def test_distance_from_rest_converges_to_the_continuous_first_order_integral():
    """With finer substeps the distance of the first 3 ticks approaches V (T - tau (1 - e^(-T/tau)))."""
    T, tau, v = 3 * P.tick, P.motor_lag, P.max_speed
    exact = v * (T - tau * (1 - np.exp(-T / tau)))
    errors = []
    for substeps in (4, 16):
        p = P.replace(substeps=substeps)
        step = jax.jit(SCENE.step)
        s = SCENE.state_at([0.0, 0.0], 0.0, FAR_BALL, p)
        for _ in range(3):
            s = step(s, PRIM["forward"], p)
        errors.append(abs(float(s.world.robot_xy[0]) / exact - 1))
    assert errors[1] < 0.025 and errors[1] < 0.35 * errors[0], errors  # first-order convergence
    assert exact < 0.5 * v * T  # the lag costs more than half the distance


@pytest.mark.parametrize("substeps", [1, 2, 3])
def test_free_ball_decays_by_0_8_per_tick(substeps):
    p = P.replace(substeps=substeps, ball_decay_period=P.tick)
    step = jax.jit(SCENE.step)
    s = SCENE.state_at([-1.0, -1.2], -np.pi / 2, [0.0, 0.0], p, ball_vel=(1.0, 0.5))
    vel, xy = [np.asarray(s.world.ball_vel)], [np.asarray(s.world.ball_xy)]
    for _ in range(5):
        s = step(s, 0, p)
        vel.append(np.asarray(s.world.ball_vel))
        xy.append(np.asarray(s.world.ball_xy))
    vel, xy = np.array(vel), np.array(xy)
    np.testing.assert_allclose(vel, np.array([1.0, 0.5]) * 0.8 ** np.arange(6)[:, None], rtol=1e-5)
    moves = np.diff(xy, axis=0)
    np.testing.assert_allclose(
        moves[1:] / moves[:-1], 0.8, rtol=1e-4
    )  # distance per tick decays too
    np.testing.assert_allclose(
        moves[:, 0] * 0.5 - moves[:, 1] * 1.0, 0.0, atol=1e-7
    )  # in a straight line


def test_ball_decay_period_reading_per_second():
    """ball_decay_period = 1 s: the speed falls by 0.8 per second, not per tick."""
    p = P.replace(ball_decay_period=1.0)
    s = SCENE.state_at([-1.0, -1.2], -np.pi / 2, [0.0, 0.0], p, ball_vel=(0.3, 0.0))
    for _ in range(30):
        s = STEP(s, PRIM["spin_left"], p)
    assert int(s.event) == RUNNING
    np.testing.assert_allclose(float(s.world.ball_vel[0]), 0.3 * 0.8 ** (30 * P.tick), rtol=1e-4)
    # Rolled distance: the integral of v0 * 0.8^t over 30 ticks (about 0.95 ticks' worth short of 1 s).
    rate = -np.log(0.8)
    expected = 0.3 * (1 - np.exp(-rate * 30 * P.tick)) / rate
    assert abs(float(s.world.ball_xy[0]) - expected) < 0.01


def test_walls_bounce_the_ball_and_hold_the_robot():
    """walls=True: a ball rolling at a side wall comes back; a robot driving at one stays in;
    neither leaves the field, so the trial runs on (no ball out, no robot out)."""
    walled = P.replace(walls=True, ball_decay_period=1.0)
    half = 0.5 * P.field_size
    s = SCENE.state_at([-1.0, -1.0], -np.pi / 2, [half - 0.2, 0.0], walled, ball_vel=(2.0, 0.0))
    xs = []
    for _ in range(20):
        s = STEP(s, PRIM["forward"], walled)
        xs.append(float(s.world.ball_xy[0]))
    assert int(s.event) == RUNNING
    assert max(xs) <= half - 0.5 * P.ball_diameter + 1e-6
    assert float(s.world.ball_vel[0]) < 0 and xs[-1] < xs[0]  # it came back
    open_field = P.replace(ball_decay_period=1.0)
    o = SCENE.state_at([-1.0, -1.0], -np.pi / 2, [half - 0.2, 0.0], open_field, ball_vel=(2.0, 0.0))
    for _ in range(20):
        o = STEP(o, PRIM["forward"], open_field)
    assert int(o.event) == BALL_OUT
    r = SCENE.state_at([0.0, -1.0], -np.pi / 2, FAR_BALL, walled)  # facing the bottom wall
    for _ in range(60):
        r = STEP(r, PRIM["forward"], walled)
    assert int(r.event) == RUNNING
    assert float(r.world.robot_xy[1]) >= -half + 0.5 * P.robot_width - 1e-6


def test_walls_leave_the_goal_mouth_open():
    walled = P.replace(walls=True)
    half = 0.5 * P.field_size
    s = SCENE.state_at([-1.0, -1.0], -np.pi / 2, [0.1, half - 0.3], walled, ball_vel=(0.0, 3.0))
    for _ in range(10):
        s = STEP(s, PRIM["backward"], walled)
    assert int(s.event) == GOAL


def test_kick_from_the_front_sends_the_ball_forward_faster_than_the_robot():
    front = 0.5 * P.robot_length + 0.5 * P.ball_diameter
    theta = 1.2
    heading = np.array([np.cos(theta), np.sin(theta)])
    robot = np.array([-0.3, -0.8])
    # 25 mm gap: contact in the tick's last substep, before any decay of the kicked ball.
    state = _settled(SCENE.state_at(robot, theta, robot + (front + 0.025) * heading, P), [1.1, 1.1])
    s = STEP(state, PRIM["forward"], P)
    vel = np.asarray(s.world.ball_vel)
    speed = np.linalg.norm(vel)
    assert speed > 1.5 * P.max_speed
    assert speed == pytest.approx(
        2 * P.max_speed, rel=1e-3
    )  # elastic off an infinitely heavy robot
    assert np.dot(vel, heading) / speed > 0.999  # straight ahead
    # The ball runs away from the robot for a while.
    s2 = STEP(s, PRIM["forward"], P)
    robot_move = np.linalg.norm(np.asarray(s2.world.robot_xy - s.world.robot_xy))
    ball_move = np.linalg.norm(np.asarray(s2.world.ball_xy - s.world.ball_xy))
    assert ball_move > 1.3 * robot_move
    # Without restitution the ball is only pushed: it moves with the robot's front.
    p0 = P.replace(ball_restitution=0.0)
    s0 = STEP(state, PRIM["forward"], p0)
    assert np.linalg.norm(np.asarray(s0.world.ball_vel)) == pytest.approx(P.max_speed, rel=1e-3)


def test_spinning_robot_kicks_with_the_face_that_moves_into_the_ball():
    """Spinning left, the right half of the front face moves forward (at omega * lateral offset)."""
    spin = 2 * P.max_speed / float(P.wheel_base)
    front = 0.5 * P.robot_length + 0.5 * P.ball_diameter
    speeds = {}
    for ly in (-0.08, 0.08):
        state = _settled(SCENE.state_at([0.0, 0.0], 0.0, [front + 0.005, ly], P), [-1.1, 1.1])
        vel = np.asarray(STEP(state, PRIM["spin_left"], P).world.ball_vel)
        speeds[ly] = np.linalg.norm(vel)
        if ly < 0:
            assert vel[0] > 0.9 * speeds[ly]  # pushed forward, along the face normal
    assert speeds[0.08] == 0.0  # that face moves away from the ball
    # Of the order of the elastic 2 * omega * offset (the offset grows as the robot turns under the ball).
    assert 0.5 * 2 * spin * 0.08 < speeds[-0.08] < 1.5 * 2 * spin * 0.08


def test_ball_never_ends_a_tick_inside_the_robot():
    key = jax.random.PRNGKey(4)
    states = SCENE.reset_batch(key, P, 256)
    # Put every ball right in front of its robot so that contacts are frequent.
    w = states.world
    ahead = jnp.stack([jnp.cos(w.theta), jnp.sin(w.theta)], -1) * 0.30
    states = states.replace(world=w.replace(ball_xy=w.robot_xy + ahead))
    prims = jax.random.randint(jax.random.PRNGKey(5), (60, 256), 0, SCENE.num_primitives)

    def body(s, a):
        s = SCENE.step_batch(s, a, P)
        gap = jax.vmap(lambda w: ball_robot_gap(w.robot_xy, w.theta, w.ball_xy, P))(s.world)
        return s, gap

    _, gaps = jax.jit(lambda s: jax.lax.scan(body, s, prims))(states)
    assert float(gaps.min()) >= 0.5 * P.ball_diameter - 1e-4


def _event_after(robot, theta, ball, ball_vel, primitive=0, wheels=(0.0, 0.0), ticks=1, params=P):
    s = _settled(SCENE.state_at(robot, theta, ball, params, ball_vel=ball_vel), wheels)
    for _ in range(ticks):
        s = STEP(s, primitive, params)
    return int(s.event), s


def test_goal_between_the_posts_and_ball_out_beside_them():
    robot, theta = [0.0, -1.0], -np.pi / 2
    assert _event_after(robot, theta, [0.0, 1.46], (0.0, 2.0))[0] == GOAL
    assert _event_after(robot, theta, [-0.4, 1.46], (0.0, 2.0))[0] == GOAL
    assert _event_after(robot, theta, [0.6, 1.46], (0.0, 2.0))[0] == BALL_OUT
    assert _event_after(robot, theta, [-0.5, 1.46], (0.0, 2.0))[0] == BALL_OUT
    # The crossing point decides, not where the ball ends the tick.
    assert _event_after(robot, theta, [0.40, 1.46], (2.0, 2.0))[0] == GOAL  # ends beside the post
    assert _event_after(robot, theta, [0.50, 1.49], (-4.0, 1.0))[0] == BALL_OUT  # ends between them
    # Side and bottom lines.
    assert _event_after(robot, theta, [1.46, 0.0], (2.0, 0.0))[0] == BALL_OUT
    assert _event_after([0.0, 1.0], np.pi / 2, [0.0, -1.46], (0.0, -2.0))[0] == BALL_OUT
    # A slow ball in the field is still running.
    assert _event_after(robot, theta, [0.0, 1.40], (0.0, 0.5))[0] == RUNNING
    # A wider goal changes the verdict: the posts are params.
    assert (
        _event_after(robot, theta, [0.6, 1.46], (0.0, 2.0), params=P.replace(goal_width=1.4))[0]
        == GOAL
    )


def test_robot_leaving_the_field_and_timeout():
    event, s = _event_after(
        [0.0, -1.47], np.pi / 2, [0.5, 0.5], (0.0, 0.0), PRIM["backward"], wheels=(-1.1, -1.1)
    )
    assert event == ROBOT_OUT
    event, _ = _event_after(
        [1.47, 0.0], 0.0, [0.5, 0.5], (0.0, 0.0), PRIM["forward"], wheels=(1.1, 1.1)
    )
    assert event == ROBOT_OUT
    p = P.replace(trial_ticks=5)
    events = [
        int(s.event)
        for s in _run(SCENE.state_at([0.0, 0.0], 0.0, FAR_BALL, p), PRIM["spin_left"], 5, p)
    ]
    assert events == [RUNNING] * 5 + [TIMEOUT]


@pytest.mark.parametrize("case", ["goal", "robot_out", "timeout"])
def test_terminal_states_are_absorbing(case):
    p = P.replace(trial_ticks=3) if case == "timeout" else P
    if case == "goal":
        _, s = _event_after([0.0, -1.0], 0.0, [0.0, 1.46], (0.0, 2.0))
    elif case == "robot_out":
        _, s = _event_after(
            [0.0, -1.47], np.pi / 2, [0.5, 0.5], (0.0, 0.0), PRIM["backward"], (-1.1, -1.1)
        )
    else:
        _, s = _event_after(
            [0.0, 0.0], 0.0, [0.0, 0.3], (0.3, 0.0), PRIM["forward"], ticks=3, params=p
        )
    assert int(s.event) == {"goal": GOAL, "robot_out": ROBOT_OUT, "timeout": TIMEOUT}[case]
    assert bool(s.done)
    for prim in range(SCENE.num_primitives):
        after = STEP(s, prim, p)
        for a, b in zip(jax.tree.leaves(s), jax.tree.leaves(after)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_observation_lags_one_tick():
    s0 = SCENE.state_at([0.0, -0.8], np.pi / 2, [0.1, 0.2], P)
    s0 = _settled(s0, [-1.1, 1.1])
    s1 = STEP(s0, PRIM["spin_left"], P)
    s2 = STEP(s1, PRIM["spin_left"], P)
    for before, after in ((s0, s1), (s1, s2)):
        pre = project_scene(before.world.robot_xy, before.world.theta, before.world.ball_xy, P)
        post = project_scene(after.world.robot_xy, after.world.theta, after.world.ball_xy, P)
        np.testing.assert_allclose(np.asarray(after.obs.x), np.asarray(pre.x), rtol=1e-5, atol=1e-4)
        assert np.abs(np.asarray(post.x) - np.asarray(pre.x)).max() > 1.0  # the pose did change
    p0 = P.replace(image_delay_ticks=0)
    s1 = STEP(s0, PRIM["spin_left"], p0)
    post = project_scene(s1.world.robot_xy, s1.world.theta, s1.world.ball_xy, p0)
    np.testing.assert_allclose(np.asarray(s1.obs.x), np.asarray(post.x), rtol=1e-5, atol=1e-4)


def test_random_resets_are_observed_jitted_and_batched():
    reset = jax.jit(lambda k: SCENE.reset_batch(k, P, 512))
    s = reset(jax.random.PRNGKey(0))
    assert s.obs.x.shape == (512, 5)
    assert bool(jnp.all(s.obs.observed)) and bool(jnp.all(s.obs.visible))
    assert bool(jnp.all(s.event == RUNNING)) and bool(jnp.all(s.t == 0))
    w = s.world
    half = 0.5 * P.field_size
    assert float(jnp.abs(w.robot_xy).max()) < half and float(jnp.abs(w.ball_xy).max()) < half
    gaps = jax.vmap(lambda r, t, b: ball_robot_gap(r, t, b, P))(w.robot_xy, w.theta, w.ball_xy)
    assert float(gaps.min()) > 0.5 * P.ball_diameter
    # The obs is the camera of the start pose, and starts differ.
    view = jax.vmap(lambda r, t, b: project_scene(r, t, b, P))(w.robot_xy, w.theta, w.ball_xy)
    np.testing.assert_allclose(np.asarray(view.x), np.asarray(s.obs.x), rtol=1e-5, atol=1e-4)
    assert len(np.unique(np.asarray(w.theta))) == 512
    # observed=False starts are not filtered on the camera: some lack the ball or the goal.
    s_any = jax.jit(lambda k: SCENE.reset_batch(k, P, 512, observed=False))(jax.random.PRNGKey(0))
    assert not bool(jnp.all(s_any.obs.observed))


def _mirror_world(s):
    w = s.world
    flip = jnp.array([-1.0, 1.0])
    theta = jnp.pi - w.theta
    theta = jnp.where(theta > jnp.pi, theta - 2 * jnp.pi, theta)
    return w.replace(
        robot_xy=w.robot_xy * flip,
        theta=theta,
        wheels=w.wheels[::-1],
        ball_xy=w.ball_xy * flip,
        ball_vel=w.ball_vel * flip,
    )


def test_dynamics_are_mirror_symmetric():
    """Reflect the world left-right and swap left/right primitives: the trajectory reflects too."""
    swap = {
        "forward": "forward",
        "backward": "backward",
        "fwd_left": "fwd_right",
        "fwd_right": "fwd_left",
        "back_left": "back_right",
        "back_right": "back_left",
        "spin_left": "spin_right",
        "spin_right": "spin_left",
    }
    mirror_prim = jnp.array([PRIM[swap[n]] for n in SCENE.primitive_names])
    n = 128
    s = SCENE.reset_batch(jax.random.PRNGKey(7), P, n)
    w = s.world
    ahead = jnp.stack([jnp.cos(w.theta), jnp.sin(w.theta)], -1) * 0.35
    s = s.replace(world=w.replace(ball_xy=w.robot_xy + ahead))  # frequent contacts
    m = s.replace(world=_mirror_world(s))
    prims = jax.random.randint(jax.random.PRNGKey(8), (30, n), 0, SCENE.num_primitives)

    def run(s, prims):
        return jax.lax.scan(lambda c, a: (SCENE.step_batch(c, a, P),) * 2, s, prims)[1]

    a = jax.jit(run)(s, prims)
    b = jax.jit(run)(m, mirror_prim[prims])
    ma = jax.vmap(jax.vmap(lambda w: _mirror_world(type("S", (), {"world": w}))))(a.world)
    for name in ("robot_xy", "ball_xy", "ball_vel", "wheels"):
        np.testing.assert_allclose(
            np.asarray(getattr(b.world, name)),
            np.asarray(getattr(ma, name)),
            atol=2e-4,
            err_msg=name,
        )
    dth = _wrap(np.asarray(b.world.theta) - np.asarray(ma.theta))
    np.testing.assert_allclose(dth, 0.0, atol=2e-4)
    np.testing.assert_array_equal(np.asarray(a.event), np.asarray(b.event))


def test_pws9_adds_a_stop_that_keeps_the_robot_still():
    scene = make_scene("paper", primitive_set="pws9")
    assert scene.num_primitives == 9 and scene.primitive_names[-1] == "stop"
    s = scene.state_at([0.2, 0.1], 0.4, FAR_BALL, P)
    s1 = jax.jit(scene.step)(s, 8, P)
    np.testing.assert_array_equal(np.asarray(s1.world.robot_xy), np.asarray(s.world.robot_xy))
    assert SCENE.num_primitives == 8 and "stop" not in SCENE.primitive_names


def test_heading_trig_series_are_float32_accurate():
    """The step's own cos / sin (quadrant reduction + series) and the substep rotation."""
    theta = np.linspace(-np.pi, np.pi, 200001).astype(np.float32)
    c, s = jax.jit(heading_cos_sin)(jnp.asarray(theta))
    exact = theta.astype(np.float64)
    np.testing.assert_allclose(np.asarray(c), np.cos(exact), atol=2.5e-7)
    np.testing.assert_allclose(np.asarray(s), np.sin(exact), atol=2.5e-7)
    angle = np.linspace(-1.0, 1.0, 2001).astype(np.float32)
    base = np.float32(0.7)
    rc, rs = rotate_cos_sin((jnp.cos(base), jnp.sin(base)), jnp.asarray(angle))
    np.testing.assert_allclose(np.asarray(rc), np.cos(0.7 + angle.astype(np.float64)), atol=3e-7)
    np.testing.assert_allclose(np.asarray(rs), np.sin(0.7 + angle.astype(np.float64)), atol=3e-7)


def test_world_keeps_its_heading_cos_sin_derived_from_theta():
    """The stored cos / sin of the heading follow theta through steps and through `replace`."""
    from sensorseg_jax.scenes.paper import heading_cos_sin

    s = jax.jit(lambda k: SCENE.reset_batch(k, P, 256))(jax.random.PRNGKey(3))
    prims = jax.random.randint(jax.random.PRNGKey(4), (30, 256), 0, SCENE.num_primitives)
    s = jax.jit(
        lambda s, ps: jax.lax.scan(lambda c, a: (SCENE.step_batch(c, a, P), None), s, ps)[0]
    )(s, prims)
    w = s.world
    c, sn = jax.vmap(heading_cos_sin)(w.theta)
    # The same function under another jit: XLA may contract to FMA differently, so 1 ulp.
    np.testing.assert_allclose(np.asarray(w.cos_theta), np.asarray(c), rtol=0, atol=1.2e-7)
    np.testing.assert_allclose(np.asarray(w.sin_theta), np.asarray(sn), rtol=0, atol=1.2e-7)
    np.testing.assert_allclose(
        np.asarray(w.cos_theta), np.cos(np.asarray(w.theta, np.float64)), atol=2e-7
    )
    turned = w.replace(theta=-w.theta)
    np.testing.assert_allclose(np.asarray(turned.sin_theta), -np.asarray(w.sin_theta), atol=2e-7)
