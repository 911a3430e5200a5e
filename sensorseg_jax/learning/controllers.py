"""Hand-written soccer controllers: the rungs of the ceiling ladder (`experiments.ceiling`).

Both controllers below share one decision law (`soccer_law`) written in the robot's
own frame (x forward, y to the left, metres): given where the ball and the two goal
posts are relative to the robot, pick one of the 8 PWS primitives for the next 33 ms
tick. They differ only in where that egocentric picture comes from:

  OracleController       the true, current world poses (a `sees_state` policy: the
                         harness hands it the SceneState). Needs a world with
                         `robot_xy`, `theta`, `ball_xy` (the `paper` scene's SoccerWorld).
  ObservationController  only what the robot senses: x1..x5, the visibility flags and
                         the lost sides of `Obs` (one tick late, as every method gets
                         them), plus the primitives it sent itself. Its memory is
                         described in its docstring.

The law, in field terms (field frame from the posts: x along the goal line, y towards
the goal, the goal line at y = field_size / 2):
  aim      the point of the goal line at the ball's x clipped to the inner mouth
           (|x| <= goal_width / 2 - aim_inset);
  behind   the point `behind` m from the ball on the aim-ball line, on the far side from
           the aim, clamped `margin` m inside the field;
  push     (phase 1) when the robot is behind the ball on that line, facing along it:
           drive at a point just beyond the ball along the line (forward / fwd_left /
           fwd_right); the front face kicks the ball along the robot's heading, the robot
           follows and kicks again. The phase holds with looser tolerances, and ends when
           the robot drifts off the line, turns away, or the ball is no longer in front.
  approach (phase 0) drive to `behind` (or, while the robot is not yet behind the ball and
           the straight path passes it, to a detour point beside the ball on the robot's side), turning on the spot for
           large heading errors and arcing for small ones; at the point, turn on the spot
           to face along the line.
"""

from __future__ import annotations

import jax.numpy as jnp

from sensorseg_jax.learning.policy import Policy
from sensorseg_jax.params import ParamError
from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.sensing.obs import Obs

PRIMITIVES = (
    "forward",
    "backward",
    "fwd_left",
    "fwd_right",
    "back_left",
    "back_right",
    "spin_left",
    "spin_right",
)
FORWARD, BACKWARD, FWD_LEFT, FWD_RIGHT, BACK_LEFT, BACK_RIGHT, SPIN_LEFT, SPIN_RIGHT = range(8)


def check_primitives(scene):
    """The controllers emit the indices of the paper's pws8 set (extra primitives after it are fine)."""
    names = tuple(scene.primitive_names)[:8]
    if names != PRIMITIVES:
        raise ParamError(
            f"scene {scene.name!r} has primitives {tuple(scene.primitive_names)}; "
            f"the soccer controllers need {PRIMITIVES} first"
        )


@pytree_dataclass
class LawConfig:
    """Distances (m) and angles (rad) of the decision law; see the module docstring."""

    behind: float = 0.36  # robot centre to ball centre when lined up to push
    margin: float = 0.12  # the behind / detour points stay this far inside the field
    aim_inset: float = 0.15  # the aim stays this far inside the posts
    detour: float = 0.45  # detour point: this far beside the ball ...
    detour_back: float = 0.1  # ... and this far behind it (along the line)
    clearance: float = 0.29  # a straight path passing the ball closer than this takes the detour
    arrive: float = 0.08  # at the behind point within this distance
    push_line: float = 0.07  # enter push: off the line by less than this ...
    push_angle: float = 0.3  # ... and heading within this of the line
    hold_line: float = 0.15  # stay in push: looser tolerances
    hold_angle: float = 0.6
    spin_above: float = 0.5  # heading error above which the robot turns on the spot
    arc_above: float = 0.12  # ... above which it arcs (fwd_left / fwd_right)
    face_within: float = (
        0.15  # at the behind point: turn on the spot until facing the line within this
    )


def _unit(v):
    return v / jnp.maximum(jnp.linalg.norm(v), 1e-6)


def _heading_step(err, cfg: LawConfig):
    """Primitive that drives forward towards a point at bearing `err` (rad, left positive)."""
    return jnp.where(
        jnp.abs(err) > cfg.spin_above,
        jnp.where(err > 0, SPIN_LEFT, SPIN_RIGHT),
        jnp.where(jnp.abs(err) > cfg.arc_above, jnp.where(err > 0, FWD_LEFT, FWD_RIGHT), FORWARD),
    )


def soccer_law(ball, post_l, post_r, pushing, params, cfg: LawConfig):
    """(primitive i32, pushing bool) from the egocentric picture (robot frame, metres)."""
    half = 0.5 * params.field_size
    centre = 0.5 * (post_l + post_r)
    ex = _unit(post_r - post_l)  # field +x in the robot frame
    ey = jnp.stack([-ex[1], ex[0]])  # field +y (towards the goal)

    def to_field(p):
        d = p - centre
        return jnp.stack([d @ ex, half + d @ ey])

    def from_field(q):
        return centre + q[0] * ex + (q[1] - half) * ey

    def clamp(q):
        lim = half - cfg.margin
        return jnp.stack([jnp.clip(q[0], -lim, lim), jnp.clip(q[1], -lim, half)])

    ball_f = to_field(ball)
    inner = jnp.maximum(0.5 * params.goal_width - cfg.aim_inset, 0.0)
    aim_f = jnp.stack([jnp.clip(ball_f[0], -inner, inner), jnp.float32(half)])
    u_f = _unit(aim_f - ball_f)
    u = u_f[0] * ex + u_f[1] * ey  # ball -> aim, robot frame
    behind = from_field(clamp(ball_f - cfg.behind * u_f))

    # Where the robot is against the line through the ball along u.
    line_off = jnp.abs(ball[0] * u[1] - ball[1] * u[0])  # distance of the robot from the line
    behind_ball = ball @ u > 0  # the ball lies ahead of the robot along u
    facing = jnp.arctan2(u[1], u[0])  # heading error to the line's direction
    in_front = (ball[0] > 0) & (jnp.abs(ball[1]) < 0.5 * params.robot_width)
    enter = behind_ball & (line_off < cfg.push_line) & (jnp.abs(facing) < cfg.push_angle)
    hold = (
        pushing
        & behind_ball
        & in_front
        & (line_off < cfg.hold_line)
        & (jnp.abs(facing) < cfg.hold_angle)
    )
    push = enter | hold
    beyond = ball + 0.25 * u
    push_prim = _heading_step(jnp.arctan2(beyond[1], beyond[0]), cfg)

    # Approach: straight to the behind point, or round the ball by a detour point.
    seg = jnp.clip((ball @ behind) / jnp.maximum(behind @ behind, 1e-6), 0.0, 1.0)
    ahead_of_ball = -(ball @ u) > -cfg.behind + cfg.arrive  # not yet behind the ball along u
    # (a behind point clamped close to the ball does not block its own path)
    clear = jnp.minimum(cfg.clearance, 0.9 * jnp.linalg.norm(behind - ball))
    blocked = ahead_of_ball & (jnp.linalg.norm(ball - seg * behind) < clear)
    n = jnp.stack([-u[1], u[0]])
    side = jnp.where((-ball) @ n >= 0, 1.0, -1.0)  # the robot's side of the line
    detour = from_field(clamp(to_field(ball + side * cfg.detour * n - cfg.detour_back * u)))
    target = jnp.where(blocked, detour, behind)
    dist = jnp.linalg.norm(target)
    arrived = ~blocked & (dist < cfg.arrive)
    face_prim = jnp.where(
        jnp.abs(facing) > cfg.face_within, jnp.where(facing > 0, SPIN_LEFT, SPIN_RIGHT), FORWARD
    )
    go_prim = _heading_step(jnp.arctan2(target[1], target[0]), cfg)
    prim = jnp.where(push, push_prim, jnp.where(arrived, face_prim, go_prim))
    return prim.astype(jnp.int32), push


def to_robot_frame(robot_xy, theta, point_xy):
    """World point -> robot frame (x forward, y left)."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    d = point_xy - robot_xy
    return jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def true_picture(world, params):
    """(ball, left post, right post) in the robot frame from a world with robot_xy / theta / ball_xy."""
    for name in ("robot_xy", "theta", "ball_xy"):
        if not hasattr(world, name):
            raise ParamError(
                f"the oracle needs a world with robot_xy, theta and ball_xy (the paper scene's); "
                f"{type(world).__name__} has no {name!r}"
            )
    half = 0.5 * params.field_size
    posts = jnp.array([[-0.5, 0.0], [0.5, 0.0]]) * params.goal_width + jnp.array([0.0, half])
    ball = to_robot_frame(world.robot_xy, world.theta, world.ball_xy)
    pl, pr = to_robot_frame(world.robot_xy, world.theta, posts)
    return ball, pl, pr


@pytree_dataclass
class OracleController(Policy):
    """The decision law on the true current poses (full state, no delay). Carry: the push phase."""

    params: object
    law: LawConfig = LawConfig()
    sees_state = True

    def init(self, state):
        return jnp.bool_(False)

    def act(self, pushing, state, key):
        ball, pl, pr = true_picture(state.world, self.params)
        return soccer_law(ball, pl, pr, pushing, self.params, self.law)


# --- the observation controller ----------------------------------------------------


@pytree_dataclass
class Belief:
    """The observation controller's memory (per env): 11 floats, 3 flags."""

    ball: jnp.ndarray  # f32[2] ball estimate, robot frame
    ball_ok: jnp.ndarray  # bool: the estimate is trusted (seen, or carried since a sighting)
    post_l: jnp.ndarray  # f32[2] goal posts, robot frame
    post_r: jnp.ndarray  # f32[2]
    wheels: jnp.ndarray  # f32[2] its model of the actual wheel speeds (the motor lag)
    motion: jnp.ndarray  # f32[3] (dx, dy, dtheta) of the last tick, in the frame before it
    pushing: jnp.ndarray  # bool: the law's push phase


def _move(p, motion):
    """A point fixed in the world, re-expressed after the robot moved by `motion`."""
    dx, dy, dth = motion[0], motion[1], motion[2]
    c, s = jnp.cos(dth), jnp.sin(dth)
    q = p - jnp.stack([dx, dy])
    return jnp.stack([c * q[0] + s * q[1], -s * q[0] + c * q[1]])


def predict_motion(wheels, primitive, params, wheel_table):
    """Its own motion over one tick from the command it sent: the scene's published
    kinematics (first-order motor lag, unicycle) integrated in `params.substeps` steps."""
    command = wheel_table[primitive] * params.max_speed
    dt = params.tick / params.substeps
    lag = jnp.exp(-dt / params.motor_lag)
    x = y = th = jnp.float32(0.0)
    wl, wr = wheels[0], wheels[1]
    for _ in range(params.substeps):
        wl = command[0] + (wl - command[0]) * lag
        wr = command[1] + (wr - command[1]) * lag
        v, omega = 0.5 * (wl + wr), (wr - wl) / params.wheel_base
        mid = th + 0.5 * omega * dt
        x, y, th = x + v * dt * jnp.cos(mid), y + v * dt * jnp.sin(mid), th + omega * dt
    return jnp.stack([x, y, th]), jnp.stack([wl, wr])


def ball_from_obs(obs: Obs, params):
    """Ball centre (robot frame) from x1 (diameter px) and x2 (image u of its centre)."""
    f = params.camera.focal_px
    depth = f * params.ball_diameter / jnp.maximum(obs.x[0], 1e-3)
    return jnp.stack([depth, -obs.x[1] * depth / f])


def depth_from_height(h, params):
    """Depth of a goal end from its projected height (px), undoing the clipping at the image's
    top / bottom rows; (depth, saturated): saturated when both are clipped (depth then an upper bound)."""
    cam = params.camera
    f, half_h = cam.focal_px, 0.5 * cam.image_height
    up, down = params.goal_height - cam.height, cam.height  # post above / below the optical axis
    z_top, z_bot = f * up / half_h, f * down / half_h  # nearer than this: clipped
    z_first = jnp.maximum(z_top, z_bot)
    unclipped = f * params.goal_height / jnp.maximum(h, 1e-3)
    rest = jnp.where(z_top >= z_bot, down, up)  # the part still unclipped
    one_clipped = f * rest / jnp.maximum(h - half_h, 1e-3)
    saturated = h >= 2 * half_h - 1e-3
    z = jnp.where(
        h <= f * params.goal_height / z_first,
        unclipped,
        jnp.where(saturated, jnp.minimum(z_top, z_bot), one_clipped),
    )
    return z, saturated


def goal_from_obs(obs: Obs, params):
    """(left post, right post, exact) from x3, x4, x5 (robot frame).

    x3 and x5 give the heights of the goal's two ends in the image, hence their depths
    (`depth_from_height`); x4 is the mean of their image positions. An end is a post,
    or the point where the goal line leaves the image at its left / right edge. Tried
    in turn, the first consistent one taken:
      both posts in view      the known width fixes their image positions around x4;
      left end at the edge    it sits at u = -W/2, so the right post is at 2 x4 + W/2;
                              the other post lies the goal's width along the line;
      right end at the edge   the mirror image;
    all three are `exact` (unless an end's height is saturated). Otherwise (both ends at
    the edges: the goal wider than the view) the line is known but not where the posts
    are on it: the centre is put at the middle of the visible part (not exact).
    """
    cam = params.camera
    f, width = cam.focal_px, params.goal_width
    half_w = 0.5 * cam.image_width
    x3, x4, x5 = obs.x[2], obs.x[3], obs.x[4]
    z_l, sat_l = depth_from_height(x3 * (1 + 0.5 * x5), params)
    z_r, sat_r = depth_from_height(x3 * (1 - 0.5 * x5), params)
    point = lambda z, u: jnp.stack([z, -u * z / f])  # noqa: E731  (depth, image u) -> robot frame
    inside = lambda u: jnp.abs(u) < half_w - 0.5  # noqa: E731
    # Both posts: (X_r - X_l)^2 + dz^2 = width^2, X = u Z / f, u_l + u_r = 2 x4.
    dz = z_r - z_l
    lat = jnp.sqrt(jnp.maximum(width**2 - dz**2, 0.0))
    spread = (lat - x4 * dz / f) / jnp.maximum((z_l + z_r) / (2 * f), 1e-6)
    ua_l, ua_r = x4 - 0.5 * spread, x4 + 0.5 * spread
    both = inside(ua_l) & inside(ua_r) & (spread > 0) & (width**2 > dz**2)
    # One end at an image edge, the other a post.
    edge_l, post_r = point(z_l, -half_w), point(z_r, 2 * x4 + half_w)
    ok_l = inside(2 * x4 + half_w) & (jnp.linalg.norm(edge_l - post_r) < width * 1.001 + 1e-3)
    far_l = post_r + width * _unit(edge_l - post_r)
    edge_r, post_l = point(z_r, half_w), point(z_l, 2 * x4 - half_w)
    ok_r = inside(2 * x4 - half_w) & (jnp.linalg.norm(edge_r - post_l) < width * 1.001 + 1e-3)
    far_r = post_l + width * _unit(edge_r - post_l)
    # Both ends at the edges: the middle of the visible part of the line.
    a, b = point(z_l, -half_w), point(z_r, half_w)
    mid, along = 0.5 * (a + b), _unit(b - a)
    pl = jnp.where(
        both,
        point(z_l, ua_l),
        jnp.where(ok_l, far_l, jnp.where(ok_r, post_l, mid - 0.5 * width * along)),
    )
    pr = jnp.where(
        both,
        point(z_r, ua_r),
        jnp.where(ok_l, post_r, jnp.where(ok_r, far_r, mid + 0.5 * width * along)),
    )
    exact = (both | ok_l | ok_r) & ~sat_l & ~sat_r
    return pl, pr, exact


@pytree_dataclass
class ObservationController(Policy):
    """The decision law on what the robot senses, with a small memory (`Belief`).

    Memory: the ball and the two goal posts as points in its own frame, its model of its
    wheel speeds, the motion of its last tick and the push phase (11 floats, 2 flags):
      - every tick all three points are moved by the motion its own command produced
        (`predict_motion`: the scene's kinematics, which the robot knows: it is its own
        body), i.e. dead reckoning; the ball is assumed to stay where it was last seen;
      - a sighting replaces the estimate: the ball always (x1, x2 fix it exactly), the
        goal when its picture is `exact` (both posts in view, unclipped; see
        `goal_from_obs`), or when no goal estimate has been exact yet (rough picture).
        Sightings are one tick old (image delay), so they are moved by the last tick's
        motion first;
      - the ball estimate is dropped when the ball should be in view but is not (it was
        kicked away or the estimate drifted); then the robot turns on the spot towards
        the side it lost the ball to (`Obs.side`) until it sees it again.
    With a trusted ball estimate it runs `soccer_law` (phases approach / face / push).

    memory=False is the same law without any of that memory: each tick's picture is
    the current sighting alone; with the ball out of view it turns towards the ball's
    lost side, with the goal out of view towards the goal's, and it does not keep the
    push phase (what a reactive controller, or a state space over x1..x5 and the lost
    sides, has to work with). With `keep_push` it keeps the push phase (one flag) and
    takes its picture from the sensor vector alone: on a scene with memory in its sensor
    vector (`scenes.memory`), the remembered features of an object out of view. That is
    the law on what a memory kind carries, with nothing of the scene's kinematics (the
    memory rungs of `experiments.ceiling`).
    """

    params: object
    wheel_table: jnp.ndarray
    law: LawConfig = LawConfig()
    delayed: bool = static(True)  # sightings are one tick old (params.image_delay_ticks == 1)
    memory: bool = static(True)
    keep_push: bool = static(False)  # memory=False only: keep the push phase
    # keep_push only: read a lost object's remembered features (a memory kind's x) through this
    # camera (the features run on past the image edges) instead of turning to its lost side
    memory_camera: object = None

    @staticmethod
    def for_scene(
        scene,
        params,
        law: LawConfig = LawConfig(),
        memory: bool = True,
        keep_push: bool = False,
        memory_camera=None,
    ):
        check_primitives(scene)
        return ObservationController(
            params=params,
            wheel_table=jnp.asarray(scene.wheel_table),
            law=law,
            delayed=bool(int(params.image_delay_ticks) > 0),
            memory=memory,
            keep_push=keep_push,
            memory_camera=memory_camera,
        )

    def init(self, obs: Obs):
        zero2 = jnp.zeros(2, jnp.float32)
        pl, pr, _ = goal_from_obs(obs, self.params)
        return Belief(
            ball=ball_from_obs(obs, self.params),
            ball_ok=obs.visible[0],
            post_l=jnp.where(obs.visible[1], pl, zero2),
            post_r=jnp.where(obs.visible[1], pr, zero2),
            wheels=zero2,
            motion=jnp.zeros(3, jnp.float32),
            pushing=jnp.bool_(False),
        ), jnp.bool_(False)

    def act(self, carry, obs: Obs, key):
        if not self.memory:
            return self._act_memoryless(carry, obs)
        b, goal_exact = carry
        p = self.params
        seen = (lambda q: _move(q, b.motion)) if self.delayed else (lambda q: q)
        # Sightings.
        ball = jnp.where(obs.visible[0], seen(ball_from_obs(obs, p)), b.ball)
        pl_m, pr_m, exact = goal_from_obs(obs, p)
        take = obs.visible[1] & (exact | ~goal_exact)
        post_l = jnp.where(take, seen(pl_m), b.post_l)
        post_r = jnp.where(take, seen(pr_m), b.post_r)
        goal_exact = goal_exact | (obs.visible[1] & exact)
        # A trusted ball that should be in view but is not: drop it.
        tan_half = 0.5 * p.camera.image_width / p.camera.focal_px
        should_see = (b.ball[0] > 0.1) & (jnp.abs(b.ball[1]) < 0.8 * tan_half * b.ball[0])
        ball_ok = obs.visible[0] | (b.ball_ok & ~(should_see & ~obs.visible[0]))
        law_prim, pushing = soccer_law(ball, post_l, post_r, b.pushing, p, self.law)
        search = jnp.where(obs.side[0] < 0, SPIN_LEFT, SPIN_RIGHT)
        prim = jnp.where(ball_ok, law_prim, search).astype(jnp.int32)
        pushing = pushing & ball_ok
        motion, wheels = predict_motion(b.wheels, prim, p, self.wheel_table)
        new = Belief(
            ball=_move(ball, motion),
            ball_ok=ball_ok,
            post_l=_move(post_l, motion),
            post_r=_move(post_r, motion),
            wheels=wheels,
            motion=motion,
            pushing=pushing,
        )
        return prim, (new, goal_exact)

    def _act_memoryless(self, carry, obs: Obs):
        p = self.params
        ball = ball_from_obs(obs, p)
        post_l, post_r, _ = goal_from_obs(obs, p)
        b, goal_exact = carry
        remembers = self.keep_push and self.memory_camera is not None
        if remembers:  # a lost object's picture from its remembered features
            wide = p.replace(camera=self.memory_camera)
            pl_m, pr_m, _ = goal_from_obs(obs, wide)
            ball = jnp.where(obs.visible[0], ball, ball_from_obs(obs, wide))
            post_l = jnp.where(obs.visible[1], post_l, pl_m)
            post_r = jnp.where(obs.visible[1], post_r, pr_m)
        pushing = b.pushing if self.keep_push else jnp.bool_(False)
        law_prim, pushing = soccer_law(ball, post_l, post_r, pushing, p, self.law)
        turn = lambda side: jnp.where(side < 0, SPIN_LEFT, SPIN_RIGHT)  # noqa: E731
        prim = jnp.where(
            ~obs.visible[0],
            turn(obs.side[0]),
            jnp.where(~obs.visible[1], turn(obs.side[1]), law_prim),
        )
        if remembers:
            prim = law_prim
        if self.keep_push:
            seen = obs.visible[0] & obs.visible[1]
            carry = (b.replace(pushing=pushing & (seen | remembers)), goal_exact)
        return prim.astype(jnp.int32), carry


def oracle_for_scene(scene, params, law: LawConfig = LawConfig()) -> OracleController:
    check_primitives(scene)
    return OracleController(params=params, law=law)


__all__ = [
    "LawConfig",
    "soccer_law",
    "OracleController",
    "ObservationController",
    "Belief",
    "oracle_for_scene",
    "predict_motion",
    "ball_from_obs",
    "goal_from_obs",
    "true_picture",
]
