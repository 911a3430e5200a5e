"""The paper scene's step with the camera model, vectorised in plain NumPy over B envs.

Written from the model's description (DESIGN.md and the docstrings of
`sensorseg_jax.scenes.paper` / `sensorseg_jax.sensing.camera`), not by translating
the JAX code: it is the baseline of `benchmarks.throughput` and a second
implementation that the tests compare the JAX step against.

Model, per tick of `tick` seconds split into `substeps`:
  wheels  follow the command first-order: w <- c + (w - c) exp(-dt / motor_lag)
  robot   v = (wl + wr) / 2, omega = (wr - wl) / W, W = 2 max_speed / max_turn_rate;
          position advanced along the mid-substep heading
  ball    moves, then its velocity is scaled by ball_decay ** (dt / ball_decay_period); if it
          touches the robot's rectangle it is put back on the surface and, when
          approaching, bounces off the moving surface with restitution e
  events  goal (ball centre crosses the top line between the posts), ball out,
          robot out (centres), time-out; terminal states are frozen
  camera  the robot sees the world before the step (image_delay_ticks = 1)

A state is a dict of arrays with a leading env axis (see `from_jax_state`).
"""

from __future__ import annotations

import numpy as np

RUNNING, GOAL, BALL_OUT, ROBOT_OUT, TIMEOUT = 0, 1, 2, 3, 4

# (left, right) wheel commands in units of max_speed, in the order of the "pws8" set.
PWS8 = np.array([[1, 1], [-1, -1], [0, 1], [1, 0], [0, -1], [-1, 0], [-1, 1], [1, -1]], np.float64)
PWS9 = np.concatenate([PWS8, [[0, 0]]])


class NumpyPaperStep:
    """Holds the params as plain floats; `step(state, primitives)` advances B envs one tick."""

    def __init__(self, params, dtype=np.float32):
        g = lambda x: float(np.asarray(x))
        self.dtype = dtype
        self.field = g(params.field_size)
        self.goal_w, self.goal_h = g(params.goal_width), g(params.goal_height)
        self.half_len, self.half_wid = 0.5 * g(params.robot_length), 0.5 * g(params.robot_width)
        self.vmax = g(params.max_speed)
        self.wheel_base = 2.0 * self.vmax / g(params.max_turn_rate)
        self.radius = 0.5 * g(params.ball_diameter)
        self.restitution = g(params.ball_restitution)
        self.substeps = int(params.substeps)
        self.dt = g(params.tick) / self.substeps
        self.lag = float(np.exp(-self.dt / g(params.motor_lag)))
        self.decay = g(params.ball_decay) ** (self.dt / g(params.ball_decay_period))
        if params.walls:
            raise ValueError("the NumPy reference step models the open field only (walls=False)")
        self.delay = int(np.asarray(params.image_delay_ticks))
        self.trial_ticks = int(np.asarray(params.trial_ticks))
        cam = params.camera
        self.img_w, self.img_h = g(cam.image_width), g(cam.image_height)
        self.focal = 0.5 * self.img_w / np.tan(np.deg2rad(0.5 * g(cam.fov_deg)))
        self.cam_h, self.near = g(cam.height), g(cam.near)
        table = {"pws8": PWS8, "pws9": PWS9}[params.primitive_set]
        self.commands = (table * self.vmax).astype(dtype)

    # --- dynamics ------------------------------------------------------------------
    def _move(self, robot, theta, wheels, cmd):
        wheels = cmd + (wheels - cmd) * self.dtype(self.lag)
        v = 0.5 * (wheels[:, 0] + wheels[:, 1])
        omega = (wheels[:, 1] - wheels[:, 0]) / self.dtype(self.wheel_base)
        heading = theta + 0.5 * self.dt * omega
        robot = robot + (v * self.dt)[:, None] * np.stack([np.cos(heading), np.sin(heading)], 1)
        theta = theta + omega * self.dtype(self.dt)
        theta = np.where(theta > np.pi, theta - 2 * np.pi, theta)
        theta = np.where(theta < -np.pi, theta + 2 * np.pi, theta).astype(self.dtype)
        return robot, theta, wheels, v, omega

    def _bounce(self, robot, theta, v, omega, ball, vel):
        """Ball against the robot's rectangle: surface point, outward normal, moving-wall bounce."""
        fwd = np.stack([np.cos(theta), np.sin(theta)], 1)
        left = np.stack([-fwd[:, 1], fwd[:, 0]], 1)
        rel = ball - robot
        bx, by = np.sum(rel * fwd, 1), np.sum(rel * left, 1)  # body frame
        qx = np.clip(bx, -self.half_len, self.half_len)
        qy = np.clip(by, -self.half_wid, self.half_wid)
        ox, oy = bx - qx, by - qy
        dist = np.hypot(ox, oy)
        inside = dist < 1e-9
        # A centre inside the body leaves through the face it is nearest to.
        depth_x, depth_y = self.half_len - np.abs(bx), self.half_wid - np.abs(by)
        via_x = depth_x < depth_y
        sgn_x, sgn_y = np.where(bx < 0, -1.0, 1.0), np.where(by < 0, -1.0, 1.0)
        safe = np.where(inside, 1.0, dist)
        nx = np.where(inside, np.where(via_x, sgn_x, 0.0), ox / safe)
        ny = np.where(inside, np.where(via_x, 0.0, sgn_y), oy / safe)
        qx = np.where(inside & via_x, sgn_x * self.half_len, qx)
        qy = np.where(inside & ~via_x, sgn_y * self.half_wid, qy)
        normal = nx[:, None] * fwd + ny[:, None] * left  # world frame
        arm = qx[:, None] * fwd + qy[:, None] * left
        # Velocity of the surface point: translation plus omega x arm.
        surf = v[:, None] * fwd + omega[:, None] * np.stack([-arm[:, 1], arm[:, 0]], 1)
        closing = np.sum((vel - surf) * normal, 1)
        touch = inside | (dist < self.radius)
        hit = touch & (closing < 0)
        vel = np.where(
            hit[:, None], vel - ((1 + self.restitution) * closing)[:, None] * normal, vel
        )
        ball = np.where(touch[:, None], robot + arm + self.radius * normal, ball)
        return ball.astype(self.dtype), vel.astype(self.dtype)

    def _event(self, ball0, ball1, robot1):
        half = 0.5 * self.field
        dy = ball1[:, 1] - ball0[:, 1]
        frac = np.clip((half - ball0[:, 1]) / np.where(dy == 0, 1.0, dy), 0.0, 1.0)
        x_at_line = ball0[:, 0] + frac * (ball1[:, 0] - ball0[:, 0])
        goal = (ball1[:, 1] > half) & (np.abs(x_at_line) < 0.5 * self.goal_w)
        ball_out = np.any(np.abs(ball1) > half, 1)
        robot_out = np.any(np.abs(robot1) > half, 1)
        return np.select([goal, ball_out, robot_out], [GOAL, BALL_OUT, ROBOT_OUT], RUNNING).astype(
            np.int32
        )

    # --- camera --------------------------------------------------------------------
    def camera(self, robot, theta, ball):
        """Features x (B, 5) and visibility (B, 2) of the poses."""
        f, hw, hh = self.focal, 0.5 * self.img_w, 0.5 * self.img_h
        c, s = np.cos(theta), np.sin(theta)

        def cam(p):  # world point(s) -> (lateral to the right, depth)
            d = p - robot
            return d[:, 0] * s - d[:, 1] * c, d[:, 0] * c + d[:, 1] * s

        lat, dep = cam(ball)
        z = np.maximum(dep, self.near)
        u, r_px = f * lat / z, f * self.radius / z
        v = f * (self.radius - self.cam_h) / z
        ball_vis = (dep > self.near) & (np.abs(u) - r_px < hw) & (np.abs(v) - r_px < hh)

        # Goal line from the left post A to the right post B, clipped to the horizontal
        # frustum (Liang-Barsky on the parameter t of A + t (B - A)).
        y = 0.5 * self.field
        la, da = cam(np.array([-0.5 * self.goal_w, y], self.dtype))
        lb, db = cam(np.array([0.5 * self.goal_w, y], self.dtype))
        k = hw / f
        lo, hi = np.zeros_like(la), np.ones_like(la)
        for g0, g1 in (
            (k * da - la, k * db - lb),
            (k * da + la, k * db + lb),
            (da - self.near, db - self.near),
        ):
            slope = g1 - g0
            with np.errstate(divide="ignore", invalid="ignore"):
                root = -g0 / slope
            lo = np.where(slope > 0, np.maximum(lo, root), lo)
            hi = np.where(slope < 0, np.minimum(hi, root), hi)
            dead = (slope == 0) & (g0 < 0)
            lo, hi = np.where(dead, 1.0, lo), np.where(dead, 0.0, hi)
        goal_vis = hi - lo > 1e-6
        ends = np.stack([lo, hi], 1)
        e_lat = la[:, None] + ends * (lb - la)[:, None]
        e_dep = np.maximum(da[:, None] + ends * (db - da)[:, None], self.near)
        eu = np.clip(f * e_lat / e_dep, -hw, hw)
        height = np.clip(f * (self.goal_h - self.cam_h) / e_dep, -hh, hh) - np.clip(
            -f * self.cam_h / e_dep, -hh, hh
        )
        swap = eu[:, 0] > eu[:, 1]
        h_l = np.where(swap, height[:, 1], height[:, 0])
        h_r = np.where(swap, height[:, 0], height[:, 1])
        x3 = 0.5 * (h_l + h_r)
        x4 = 0.5 * (eu[:, 0] + eu[:, 1])
        x5 = (h_l - h_r) / np.where(x3 > 0, x3, 1.0)
        x = np.stack(
            [2 * r_px * ball_vis, u * ball_vis, x3 * goal_vis, x4 * goal_vis, x5 * goal_vis], 1
        )
        return x.astype(self.dtype), np.stack([ball_vis, goal_vis], 1)

    # --- one tick --------------------------------------------------------------------
    def step(self, state: dict, primitives) -> dict:
        robot, theta, wheels = state["robot_xy"], state["theta"], state["wheels"]
        ball, vel = state["ball_xy"], state["ball_vel"]
        cmd = self.commands[primitives]
        for _ in range(self.substeps):
            robot, theta, wheels, v, omega = self._move(robot, theta, wheels, cmd)
            ball = ball + vel * self.dtype(self.dt)
            vel = vel * self.dtype(self.decay)
            ball, vel = self._bounce(robot, theta, v, omega, ball, vel)
        t = state["t"] + 1
        event = self._event(state["ball_xy"], ball, robot)
        event = np.where((event == RUNNING) & (t >= self.trial_ticks), TIMEOUT, event).astype(
            np.int32
        )
        if self.delay:
            x, vis = self.camera(state["robot_xy"], state["theta"], state["ball_xy"])
        else:
            x, vis = self.camera(robot, theta, ball)
        seen_side = np.where(x[:, [1, 3]] < 0, -1, 1)
        side = np.where(vis, seen_side, state["side"]).astype(np.int32)
        new = dict(
            robot_xy=robot,
            theta=theta,
            wheels=wheels,
            ball_xy=ball,
            ball_vel=vel,
            x=x,
            visible=vis,
            side=side,
            event=event,
            t=t.astype(np.int32),
        )
        done = state["event"] != RUNNING
        return {
            key: np.where(done.reshape((-1,) + (1,) * (val.ndim - 1)), state[key], val)
            for key, val in new.items()
        }


def from_jax_state(state, dtype=np.float32) -> dict:
    """A batched `SceneState` of the paper scene -> the dict of NumPy arrays used here."""
    w, o = state.world, state.obs
    f = lambda a: np.asarray(a, dtype)
    return dict(
        robot_xy=f(w.robot_xy),
        theta=f(w.theta),
        wheels=f(w.wheels),
        ball_xy=f(w.ball_xy),
        ball_vel=f(w.ball_vel),
        x=f(o.x),
        visible=np.asarray(o.visible),
        side=np.asarray(o.side),
        event=np.asarray(state.event),
        t=np.asarray(state.t),
    )


__all__ = ["NumpyPaperStep", "from_jax_state", "PWS8", "PWS9"]
