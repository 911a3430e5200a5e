"""Simulation II: the paper's own kinematic soccer world, in pure JAX.

A PWS robot (two wheels, each forward / stop / back) pushes a ball into a goal on
the top line of a square field. Kinematics, not physics: the wheel speeds follow
the command with a first-order lag, the ball bounces elastically off the moving
(infinitely heavy) robot and loses speed x0.8 per `ball_decay_period`; the field
is open or walled (`walls`). The robot sees the world
through `sensing.camera` one tick late. Field centred at the origin, goal at
y = +field_size / 2.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from sensorseg_jax.params import ParamError, SoccerParams, prepare_soccer, soccer_constants
from sensorseg_jax.pytree import pytree_dataclass
from sensorseg_jax.scenes.base import (
    BALL_OUT,
    GOAL,
    ROBOT_OUT,
    RUNNING,
    Scene,
    SceneState,
    freeze_if_done,
    pooled_rejection,
    timeout_event,
)
from sensorseg_jax.sensing.camera import FEATURE_NAMES, FEATURE_RANGES, project_scene, update_memory

# (left, right) wheel commands in units of max_speed.
PRIMITIVE_SETS = {
    "pws8": (
        ("forward", (1, 1)),
        ("backward", (-1, -1)),
        ("fwd_left", (0, 1)),
        ("fwd_right", (1, 0)),
        ("back_left", (0, -1)),
        ("back_right", (-1, 0)),
        ("spin_left", (-1, 1)),
        ("spin_right", (1, -1)),
    ),
}
PRIMITIVE_SETS["pws9"] = PRIMITIVE_SETS["pws8"] + (("stop", (0, 0)),)


@pytree_dataclass
class SoccerWorld:
    robot_xy: jnp.ndarray  # f32[2] robot centre
    theta: jnp.ndarray  # f32 heading (rad), 0 = +x, pi/2 = towards the goal
    wheels: jnp.ndarray  # f32[2] actual (left, right) wheel speeds, m/s
    ball_xy: jnp.ndarray  # f32[2]
    ball_vel: jnp.ndarray  # f32[2]
    # heading_cos_sin(theta), derived, never set by hand (`make_world`, `replace` keep it). XLA on
    # CPU would recompute the reduction and series in every fusion that uses them; stored with
    # the state they are computed once per tick (measured: docs/results.md, Performance).
    cos_theta: jnp.ndarray  # f32
    sin_theta: jnp.ndarray  # f32

    def replace(self, **changes) -> "SoccerWorld":
        """dataclasses.replace that re-derives the heading's cos / sin when theta changes."""
        if "theta" in changes:
            changes["cos_theta"], changes["sin_theta"] = heading_cos_sin(changes["theta"])
        return dataclasses.replace(self, **changes)

    def rederived(self) -> "SoccerWorld":
        """The same world with cos / sin afresh from theta (the substeps' series drift by ulps)."""
        return self.replace(theta=self.theta)


def make_world(robot_xy, theta, wheels, ball_xy, ball_vel) -> SoccerWorld:
    c, s = heading_cos_sin(theta)
    return SoccerWorld(
        robot_xy=robot_xy,
        theta=theta,
        wheels=wheels,
        ball_xy=ball_xy,
        ball_vel=ball_vel,
        cos_theta=c,
        sin_theta=s,
    )


def wheel_commands(primitive_set: str):
    if primitive_set not in PRIMITIVE_SETS:
        raise ParamError(f"unknown primitive_set={primitive_set!r}; known: {tuple(PRIMITIVE_SETS)}")
    return jnp.array([cmd for _, cmd in PRIMITIVE_SETS[primitive_set]], jnp.float32)


def ball_robot_gap(robot_xy, theta, ball_xy, params):
    """Distance from the ball centre to the robot's rectangle (negative inside)."""
    k = soccer_constants(params)
    lx, ly = _to_body(robot_xy, theta, ball_xy)
    ox = jnp.abs(lx) - k.half_length
    oy = jnp.abs(ly) - k.half_width
    outside = jnp.sqrt(jnp.maximum(ox, 0.0) ** 2 + jnp.maximum(oy, 0.0) ** 2)
    return outside + jnp.minimum(jnp.maximum(ox, oy), 0.0)


def _to_body(robot_xy, theta, point_xy, cos_sin=None):
    """World point -> robot frame (x forward, y to the left)."""
    c, s = (jnp.cos(theta), jnp.sin(theta)) if cos_sin is None else cos_sin
    dx, dy = point_xy[0] - robot_xy[0], point_xy[1] - robot_xy[1]
    return c * dx + s * dy, -s * dx + c * dy


def collide(robot_xy, theta, v, omega, ball_xy, ball_vel, params, cos_sin=None):
    """Elastic bounce of the ball off the moving rectangle; the ball is pushed out of it.

    Written with scalar components: under `vmap` every quantity is one contiguous
    [B] vector, which XLA vectorises far better than many [B, 2] arrays.
    `cos_sin` (cos theta, sin theta), when the caller has them, saves the trig.
    """
    k = soccer_constants(params)
    radius, hx, hy = k.ball_radius, k.half_length, k.half_width
    c, s = (jnp.cos(theta), jnp.sin(theta)) if cos_sin is None else cos_sin
    lx, ly = _to_body(robot_xy, theta, ball_xy, (c, s))
    cx, cy = jnp.clip(lx, -hx, hx), jnp.clip(ly, -hy, hy)
    dx, dy = lx - cx, ly - cy
    dist = jnp.sqrt(dx * dx + dy * dy)
    inside = dist < 1e-9
    # Centre inside the body: leave through the nearest face.
    through_x = (hx - jnp.abs(lx)) < (hy - jnp.abs(ly))
    sx, sy = jnp.where(lx < 0, -1.0, 1.0), jnp.where(ly < 0, -1.0, 1.0)
    safe = jnp.where(inside, 1.0, dist)
    nx = jnp.where(inside, jnp.where(through_x, sx, 0.0), dx / safe)
    ny = jnp.where(inside, jnp.where(through_x, 0.0, sy), dy / safe)
    px = jnp.where(inside & through_x, sx * hx, cx)
    py = jnp.where(inside & ~through_x, sy * hy, cy)
    # Back to the world frame: normal, lever arm, velocity of the contact point.
    nwx, nwy = c * nx - s * ny, s * nx + c * ny
    awx, awy = c * px - s * py, s * px + c * py
    vpx, vpy = v * c - omega * awy, v * s + omega * awx
    approach = (ball_vel[0] - vpx) * nwx + (ball_vel[1] - vpy) * nwy
    touching = inside | (dist < radius)
    hit = touching & (approach < 0)
    push = k.push * approach
    new_vel = jnp.stack(
        [
            jnp.where(hit, ball_vel[0] - push * nwx, ball_vel[0]),
            jnp.where(hit, ball_vel[1] - push * nwy, ball_vel[1]),
        ]
    )
    new_xy = jnp.stack(
        [
            jnp.where(touching, robot_xy[0] + awx + radius * nwx, ball_xy[0]),
            jnp.where(touching, robot_xy[1] + awy + radius * nwy, ball_xy[1]),
        ]
    )
    return new_xy, new_vel


def hold_inside_walls(robot_xy, ball_xy, ball_vel, params):
    """Walls on the four sides, the goal mouth open (`SoccerParams.walls`).

    The ball bounces off a wall elastically (mirrored about the line its centre can
    reach); inside the mouth it passes and scores. The robot's centre is held half a
    robot width from the walls: a kinematic stand-in for a robot pressed against one.
    """
    k = soccer_constants(params)
    lim = k.wall_limit
    x, y = ball_xy[0], ball_xy[1]
    vx, vy = ball_vel[0], ball_vel[1]
    vx = jnp.where(x > lim, -jnp.abs(vx), jnp.where(x < -lim, jnp.abs(vx), vx))
    x = jnp.where(x > lim, 2 * lim - x, jnp.where(x < -lim, -2 * lim - x, x))
    top = (y > lim) & (jnp.abs(x) >= k.half_goal)
    vy = jnp.where(top, -jnp.abs(vy), jnp.where(y < -lim, jnp.abs(vy), vy))
    y = jnp.where(top, 2 * lim - y, jnp.where(y < -lim, -2 * lim - y, y))
    room = k.wall_room
    return jnp.clip(robot_xy, -room, room), jnp.stack([x, y]), jnp.stack([vx, vy])


def rotate_cos_sin(cos_sin, angle):
    """(cos, sin) of theta + angle from those of theta, for the small angle turned in a substep.

    XLA on CPU recomputes a transcendental in every fusion that uses it, so the step
    takes cos / sin of the heading once per tick and turns them with these series
    (degree 8 / 9: float32-exact for |angle| <= 1 rad; `SoccerParams.validate`
    bounds max_turn_rate * tick / substeps by 1).
    """
    c, s = cos_sin
    a2 = angle * angle
    ca = 1.0 - 0.5 * a2 * (1.0 - a2 / 12.0 * (1.0 - a2 / 30.0 * (1.0 - a2 / 56.0)))
    sa = angle * (1.0 - a2 / 6.0 * (1.0 - a2 / 20.0 * (1.0 - a2 / 42.0 * (1.0 - a2 / 72.0))))
    return c * ca - s * sa, s * ca + c * sa


def heading_cos_sin(theta):
    """(cos, sin) of a heading in [-pi, pi]: quadrant reduction and the series above."""
    quadrant = jnp.round(theta * (2.0 / jnp.pi))
    c, s = rotate_cos_sin((jnp.float32(1.0), jnp.float32(0.0)), theta - quadrant * (0.5 * jnp.pi))
    q = quadrant.astype(jnp.int32) & 3
    cq = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    sq = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    return cq, sq


class PaperScene(Scene):
    """The `paper` scene: kinematic soccer with the camera model, per env."""

    name = "paper"
    feature_names = FEATURE_NAMES
    feature_ranges = FEATURE_RANGES
    num_objects = 2

    def __init__(self, primitive_set: str = "pws8"):
        self.wheel_table = wheel_commands(primitive_set)
        self.primitive_set = primitive_set
        self.primitive_names = tuple(name for name, _ in PRIMITIVE_SETS[primitive_set])

    def default_params(self) -> SoccerParams:
        return SoccerParams()

    def prepare(self, params: SoccerParams) -> SoccerParams:
        return prepare_soccer(params)

    # --- observation -------------------------------------------------------------
    def view(self, world: SoccerWorld, params):
        return project_scene(world.robot_xy, world.theta, world.ball_xy, params)

    def _state(self, world, prev_side, event, t, params):
        return SceneState(
            world=world,
            obs=update_memory(prev_side, self.view(world, params)),
            event=jnp.asarray(event, jnp.int32),
            t=jnp.asarray(t, jnp.int32),
        )

    def state_at(self, robot_xy, theta, ball_xy, params, ball_vel=(0.0, 0.0)) -> SceneState:
        """A resting state at a chosen pose (for tests, figures and parity checks)."""
        world = make_world(
            robot_xy=jnp.asarray(robot_xy, jnp.float32),
            theta=jnp.asarray(theta, jnp.float32),
            wheels=jnp.zeros(2),
            ball_xy=jnp.asarray(ball_xy, jnp.float32),
            ball_vel=jnp.asarray(ball_vel, jnp.float32),
        )
        return self._state(world, None, RUNNING, 0, params)

    # --- reset ---------------------------------------------------------------------
    def _draw_world(self, key, params: SoccerParams):
        k_robot, k_theta, k_ball = jax.random.split(key, 3)
        k = soccer_constants(params)
        robot_room, ball_room = k.robot_room, k.ball_room
        return make_world(
            robot_xy=jax.random.uniform(k_robot, (2,), minval=-robot_room, maxval=robot_room),
            theta=jax.random.uniform(k_theta, (), minval=-jnp.pi, maxval=jnp.pi),
            wheels=jnp.zeros(2),
            ball_xy=jax.random.uniform(k_ball, (2,), minval=-ball_room, maxval=ball_room),
            ball_vel=jnp.zeros(2),
        )

    def _acceptable(self, world, params, observed):
        clear = (
            ball_robot_gap(world.robot_xy, world.theta, world.ball_xy, params)
            > soccer_constants(params).clearance
        )
        if not observed:
            return clear
        return clear & jnp.all(self.view(world, params).visible)

    def reset(self, key, params: SoccerParams, observed: bool = True) -> SceneState:
        """Rejection-sample robot pose and ball until the start is acceptable.

        observed=True (the paper's starts): ball and goal both in view.
        """

        def draw(carry):
            k, _ = carry
            k, sub = jax.random.split(k)
            return k, self._draw_world(sub, params)

        init = draw((key, self._draw_world(key, params)))
        _, world = jax.lax.while_loop(
            lambda c: ~self._acceptable(c[1], params, observed), draw, init
        )
        return self._state(world, None, RUNNING, 0, params)

    def reset_batch(
        self, key, params: SoccerParams, num_envs: int, observed: bool = True
    ) -> SceneState:
        """`num_envs` starts from the same distribution as `reset`, sampled in flat pools."""
        worlds = pooled_rejection(
            lambda k: self._draw_world(k, params),
            lambda w: self._acceptable(w, params, observed),
            key,
            num_envs,
            proposals=min(max(32 * num_envs, 4096), 1 << 18),
        )
        return jax.vmap(lambda w: self._state(w, None, RUNNING, 0, params))(worlds)

    # --- step ----------------------------------------------------------------------
    def _substep(self, world: SoccerWorld, command, params: SoccerParams) -> SoccerWorld:
        """One substep. The heading's (cos, sin) turn by the series, and theta by the same angle."""
        k = soccer_constants(params)
        dt, lag = k.dt, k.lag
        wl = command[0] + (world.wheels[0] - command[0]) * lag
        wr = command[1] + (world.wheels[1] - command[1]) * lag
        # Products of constants are taken once (k.*), as XLA folds them when the params are
        # Python floats: traced params then give the same bits.
        v = 0.5 * (wl + wr)
        omega = (wr - wl) * k.inv_wheel_base
        half_turn = (wr - wl) * k.half_turn_per_speed  # 0.5 * omega * dt
        c_mid, s_mid = rotate_cos_sin((world.cos_theta, world.sin_theta), half_turn)  # mid-substep
        advance = (wl + wr) * k.half_dt  # v * dt
        robot_xy = jnp.stack(
            [world.robot_xy[0] + advance * c_mid, world.robot_xy[1] + advance * s_mid]
        )
        cos_sin = rotate_cos_sin((c_mid, s_mid), half_turn)
        theta = world.theta + (wr - wl) * k.turn_per_speed  # omega * dt
        theta = jnp.where(
            theta > jnp.pi,
            theta - 2 * jnp.pi,
            jnp.where(theta < -jnp.pi, theta + 2 * jnp.pi, theta),
        )
        ball_xy = world.ball_xy + world.ball_vel * dt
        ball_vel = world.ball_vel * k.ball_decay_step
        ball_xy, ball_vel = collide(robot_xy, theta, v, omega, ball_xy, ball_vel, params, cos_sin)
        if params.walls:
            robot_xy, ball_xy, ball_vel = hold_inside_walls(robot_xy, ball_xy, ball_vel, params)
        return SoccerWorld(
            robot_xy=robot_xy,
            theta=theta,
            wheels=jnp.stack([wl, wr]),
            ball_xy=ball_xy,
            ball_vel=ball_vel,
            cos_theta=cos_sin[0],
            sin_theta=cos_sin[1],
        )

    def event(self, before: SoccerWorld, after: SoccerWorld, params: SoccerParams):
        k = soccer_constants(params)
        half = k.half_field
        (x0, y0), (x1, y1) = before.ball_xy, after.ball_xy
        crossed_top = y1 > half
        frac = jnp.clip((half - y0) / jnp.where(y1 != y0, y1 - y0, 1.0), 0.0, 1.0)
        x_cross = x0 + frac * (x1 - x0)
        goal = crossed_top & (jnp.abs(x_cross) < k.half_goal)
        # Per component, not jnp.any over [2]: a reduction over the minor axis of a [B, 2] array
        # is a slow loop on XLA CPU (docs/results.md, Performance).
        ball_out = (jnp.abs(after.ball_xy[0]) > half) | (jnp.abs(after.ball_xy[1]) > half)
        robot_out = (jnp.abs(after.robot_xy[0]) > half) | (jnp.abs(after.robot_xy[1]) > half)
        return jnp.where(
            goal, GOAL, jnp.where(ball_out, BALL_OUT, jnp.where(robot_out, ROBOT_OUT, RUNNING))
        )

    def step(self, state: SceneState, primitive, params: SoccerParams) -> SceneState:
        # (left, right) as two [B] lookups under vmap: faster than one [B, 2] gather and its split.
        command = (
            self.wheel_table[:, 0][primitive] * params.max_speed,
            self.wheel_table[:, 1][primitive] * params.max_speed,
        )
        world = state.world
        for _ in range(params.substeps):
            world = self._substep(world, command, params)
        world = world.rederived()
        t = state.t + 1
        event = timeout_event(self.event(state.world, world, params), t, params.trial_ticks)
        # One tick of image-processing delay: the robot sees the pose it had before the step.
        seen = jax.tree.map(
            lambda old, new: jnp.where(params.image_delay_ticks > 0, old, new), state.world, world
        )
        view = project_scene(
            seen.robot_xy,
            seen.theta,
            seen.ball_xy,
            params,
            cos_sin=(seen.cos_theta, seen.sin_theta),
        )
        obs = update_memory(state.obs.side, view)
        new = SceneState(world=world, obs=obs, event=event, t=t)
        return freeze_if_done(state, new)
