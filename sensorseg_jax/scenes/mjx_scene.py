"""The `mjx` scene: the paper's soccer task on MuJoCo physics, batched with MJX.

The model is `mjcf.build_mjcf(params)`, moved to the device once with
`mjx.put_model`. One tick (33 ms, one action primitive) is a `lax.scan` of
`physics.substeps` calls of `mjx.step`. Everything else is the paper scene's:
the same 8 primitives (mapped to wheel speeds by `mjcf.wheel_targets`), the same
rejection-sampled starts, the same projective camera model `project_scene` applied
to the MJX body poses with the same one-tick image delay and lost-side memory, and
the same events (goal, ball out, robot out, time-out).

Per env and pure like every scene: `reset(key, params, observed)` and
`step(state, primitive, params)`; callers vmap. `state.world` is an `MjxWorld`
holding the `mjx.Data` and the key for sensor noise.

Params are `MjxSceneParams` (SoccerParams + `physics: MjxParams`). The geometry is
baked into the MJCF when the scene is built (`MjxScene(params=...)`); the physics
numbers in `mjcf.tunable_values` (timestep, friction, ball damping and centre of
mass, the motor filter) follow the params passed to `step`, so they can be traced
and swept with vmap. `MjxScene(standin=True)` starts from the "real robot"
stand-in (`MjxParams.standin()`): a physics stand-in for the paper's real-robot
disturbances, not a real robot.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from sensorseg_jax.pytree import is_concrete, pytree_dataclass
from sensorseg_jax.scenes import cpu_linalg, register_scene
from sensorseg_jax.scenes.base import RUNNING, Scene, SceneState, freeze_if_done, timeout_event
from sensorseg_jax.scenes.mjcf import (
    MjxParams,
    MjxSceneParams,
    ModelIndex,
    build_model,
    check_baked,
    tunable_values,
    wheel_targets,
)
from sensorseg_jax.scenes.paper import PRIMITIVE_SETS, PaperScene, SoccerWorld, wheel_commands
from sensorseg_jax.sensing.camera import FEATURE_NAMES, FEATURE_RANGES, project_scene, update_memory


@pytree_dataclass
class MjxWorld:
    data: mjx.Data  # the MJX state of one env, its empty arrays as None (see `compact`)
    key: jnp.ndarray  # PRNG key of the sensor noise


def compact(data: mjx.Data) -> mjx.Data:
    """`data` with its zero-size arrays (mocap, sensors, tendons: none here) set to None.

    Generic pytree code over batches of states, such as reshaping every leaf with
    `reshape((-1,) + shape[2:])`, fails on an empty leaf; without them it cannot.
    `MjxScene.full_data` puts them back before MJX steps.
    """
    return jax.tree.map(lambda x: None if x.size == 0 else x, data)


@pytree_dataclass
class Poses:
    """What the camera model and the events read (the paper world's field names)."""

    robot_xy: jnp.ndarray
    theta: jnp.ndarray
    ball_xy: jnp.ndarray


def _wrap(angle):
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


class MjxScene(Scene):
    """The `mjx` scene (see the module docstring)."""

    name = "mjx"
    feature_names = FEATURE_NAMES
    num_objects = 2

    def __init__(
        self,
        params: MjxSceneParams | None = None,
        standin: bool = False,
        primitive_set: str | None = None,
    ):
        physics = MjxParams.standin() if standin else MjxParams()
        if params is None:
            params = MjxSceneParams(physics=physics)
        elif not isinstance(params, MjxSceneParams):  # plain SoccerParams: add the physics
            params = MjxSceneParams(
                **{f.name: getattr(params, f.name) for f in dataclasses.fields(params)},
                physics=physics,
            )
        if primitive_set is not None:
            params = params.replace(primitive_set=primitive_set)
        self.params = params.validate()
        self.primitive_set = self.params.primitive_set
        self.wheel_table = wheel_commands(self.primitive_set)
        self.primitive_names = tuple(name for name, _ in PRIMITIVE_SETS[self.primitive_set])
        scale = float(np.asarray(self.params.physics.image_scale))
        # The stand-in's reduced image shrinks every pixel feature (x1..x4), not x5.
        self.feature_ranges = tuple(
            (lo * scale, hi * scale) if i < 4 else (lo, hi)
            for i, (lo, hi) in enumerate(FEATURE_RANGES)
        )
        self.mj_model = build_model(self.params)
        self.index = ModelIndex.of(self.mj_model)
        self.model = mjx.put_model(self.mj_model, impl="jax")
        self._template = mjx.make_data(self.model)
        self._paper = PaperScene(self.primitive_set)
        self._rest_qpos = self._settled_qpos()

    def default_params(self) -> MjxSceneParams:
        return self.params

    # --- model and poses -----------------------------------------------------------
    def _settled_qpos(self) -> np.ndarray:
        """qpos after the robot and ball have sunk into their resting contact depth."""
        data = mujoco.MjData(self.mj_model)
        i = self.index
        data.qpos[i.ball_qpos : i.ball_qpos + 2] = (1.0, 1.0)  # apart from the robot
        for _ in range(200):
            mujoco.mj_step(self.mj_model, data)
        qpos = np.array(data.qpos)
        qpos[i.robot_qpos : i.robot_qpos + 2] = 0.0
        qpos[i.robot_qpos + 3] = 0.0
        qpos[i.ball_qpos : i.ball_qpos + 2] = 0.0
        return qpos

    def model_for(self, params: MjxSceneParams) -> mjx.Model:
        """The MJX model with the array-valued physics params applied (traceable)."""
        if is_concrete(params.field_size):
            check_baked(params, self.params)
        v = tunable_values(params, jnp)
        m, i = self.model, self.index
        pairs = jnp.array(i.wheel_pairs)
        friction = m.pair_friction.at[pairs, :2].set(v["wheel_friction"])
        friction = friction.at[i.ball_floor_pair, :2].set(v["ball_friction"])
        return m.replace(
            opt=m.opt.replace(timestep=jnp.asarray(v["timestep"], jnp.float32)),
            actuator_dynprm=m.actuator_dynprm.at[:, 0].set(v["filter_lag"]),
            pair_friction=friction,
            pair_solref=m.pair_solref.at[pairs, 0].set(2.0 * v["timestep"]),
            dof_damping=m.dof_damping.at[i.ball_dof : i.ball_dof + 3].set(v["ball_damping"]),
            body_ipos=m.body_ipos.at[i.ball_body, 0].set(v["ball_com_offset"]),
        )

    def full_data(self, data: mjx.Data) -> mjx.Data:
        """The complete `mjx.Data` of a compacted one (empty arrays restored)."""
        return jax.tree.map(lambda t, x: t if x is None else x, self._template, data)

    def poses(self, world: MjxWorld) -> Poses:
        q, i = world.data.qpos, self.index  # [..., nq]: works batched too
        return Poses(
            robot_xy=q[..., i.robot_qpos : i.robot_qpos + 2],
            theta=_wrap(q[..., i.robot_qpos + 3]),
            ball_xy=q[..., i.ball_qpos : i.ball_qpos + 2],
        )

    def world_at(self, robot_xy, theta, ball_xy, key=None, ball_vel=(0.0, 0.0)) -> MjxWorld:
        """A state at rest at the given pose (ball optionally moving)."""
        i = self.index
        qpos = jnp.asarray(self._rest_qpos, jnp.float32)
        qpos = qpos.at[i.robot_qpos : i.robot_qpos + 2].set(jnp.asarray(robot_xy, jnp.float32))
        qpos = qpos.at[i.robot_qpos + 3].set(jnp.asarray(theta, jnp.float32))
        qpos = qpos.at[i.ball_qpos : i.ball_qpos + 2].set(jnp.asarray(ball_xy, jnp.float32))
        vel = jnp.asarray(ball_vel, jnp.float32)
        radius = 0.5 * self.params.ball_diameter
        qvel = jnp.zeros(self.mj_model.nv, jnp.float32)
        # A moving ball starts rolling: spin about the horizontal axis normal to its velocity.
        qvel = qvel.at[i.ball_dof : i.ball_dof + 2].set(vel)
        qvel = qvel.at[i.ball_dof + 3 : i.ball_dof + 5].set(jnp.stack([-vel[1], vel[0]]) / radius)
        return MjxWorld(
            data=self.data_at(qpos, qvel), key=jax.random.PRNGKey(0) if key is None else key
        )

    def data_at(self, qpos, qvel) -> mjx.Data:
        """The engine's physics state for these positions and velocities (actuators at rest)."""
        return compact(self._template.replace(qpos=qpos, qvel=qvel))

    # --- observation -----------------------------------------------------------------
    def view(self, poses: Poses, params: MjxSceneParams):
        """The noiseless camera view (on the stand-in's reduced image when so set)."""
        return project_scene(
            poses.robot_xy,
            poses.theta,
            poses.ball_xy,
            params.replace(camera=params.observed_camera),
        )

    def observe(self, poses: Poses, prev_side, key, params: MjxSceneParams):
        view = self.view(poses, params)
        ph = params.physics
        noise = jax.random.normal(key, (5,)) * ph.noise_px
        # x5 = (hL - hR) / x3: height noise of std s on each end gives ~ sqrt(2) s / x3.
        noise = noise.at[4].multiply(jnp.sqrt(2.0) / jnp.maximum(view.x[2], 1.0))
        x = view.x + noise
        if ph.quantize:
            x = x.at[:4].set(jnp.round(x[:4]))
        x = x.at[0].set(jnp.maximum(x[0], 0.0)).at[2].set(jnp.maximum(x[2], 0.0))
        x = x.at[4].set(jnp.clip(x[4], -1.0, 1.0))
        seen = jnp.repeat(view.visible, jnp.array([2, 3]), total_repeat_length=5)
        view = view.replace(x=jnp.where(seen, x, 0.0).astype(jnp.float32))
        return update_memory(prev_side, view)

    # --- reset ---------------------------------------------------------------------
    def _start(self, start: SoccerWorld, key, params: MjxSceneParams) -> SceneState:
        k_noise, k_next = jax.random.split(key)
        world = self.world_at(start.robot_xy, start.theta, start.ball_xy, k_next)
        obs = self.observe(self.poses(world), None, k_noise, params)
        return SceneState(world=world, obs=obs, event=jnp.int32(RUNNING), t=jnp.int32(0))

    def reset(self, key, params: MjxSceneParams, observed: bool = True) -> SceneState:
        """The paper scene's rejection-sampled start (ball and goal in view), at rest."""
        k_start, k_world = jax.random.split(key)
        return self._start(self._paper.reset(k_start, params, observed).world, k_world, params)

    def reset_batch(
        self, key, params: MjxSceneParams, num_envs: int, observed: bool = True
    ) -> SceneState:
        """The paper scene's pooled batch of starts (same distribution as `reset`)."""
        k_start, k_world = jax.random.split(key)
        starts = self._paper.reset_batch(k_start, params, num_envs, observed).world
        keys = jax.random.split(k_world, num_envs)
        return jax.vmap(lambda w, k: self._start(w, k, params))(starts, keys)

    def state_at(
        self, robot_xy, theta, ball_xy, params, ball_vel=(0.0, 0.0), key=None
    ) -> SceneState:
        """A resting state at a chosen pose (for tests, figures and parity checks)."""
        world = self.world_at(robot_xy, theta, ball_xy, key, ball_vel)
        k_noise, k_next = jax.random.split(world.key)
        obs = self.observe(self.poses(world), None, k_noise, params)
        return SceneState(
            world=world.replace(key=k_next), obs=obs, event=jnp.int32(RUNNING), t=jnp.int32(0)
        )

    # --- step ------------------------------------------------------------------------
    def physics_tick(self, data: mjx.Data, command, params: MjxSceneParams) -> mjx.Data:
        """One 33 ms tick of physics: a scan of mjx.step under a paper wheel command (m/s)."""
        model = self.model_for(params)
        left, right = wheel_targets(command, params)
        data = self.full_data(data).replace(ctrl=jnp.stack([left, right]).astype(data.ctrl.dtype))
        data, _ = jax.lax.scan(
            lambda d, _: (mjx.step(model, d), None), data, None, length=params.physics.substeps
        )
        return compact(data)

    def step(self, state: SceneState, primitive, params: MjxSceneParams) -> SceneState:
        return self.step_command(state, self.wheel_table[primitive] * params.max_speed, params)

    def step_command(self, state: SceneState, command, params: MjxSceneParams) -> SceneState:
        """`step` with any (left, right) wheel command in m/s instead of a primitive."""
        world = state.world
        data = self.physics_tick(world.data, command, params)
        before, after = self.poses(world), self.poses(MjxWorld(data=data, key=world.key))
        t = state.t + 1
        event = timeout_event(self._paper.event(before, after, params), t, params.trial_ticks)
        # One tick of image-processing delay: the robot sees the pose it had before the step.
        seen = jax.tree.map(
            lambda old, new: jnp.where(params.image_delay_ticks > 0, old, new), before, after
        )
        k_noise, k_next = jax.random.split(world.key)
        obs = self.observe(seen, state.obs.side, k_noise, params)
        new = SceneState(world=MjxWorld(data=data, key=k_next), obs=obs, event=event, t=t)
        return freeze_if_done(state, new)


# MJX's batched Cholesky solves can deadlock jaxlib 0.10's CPU LAPACK kernels: see cpu_linalg.
cpu_linalg.install()
register_scene("mjx", MjxScene)

__all__ = ["MjxScene", "MjxWorld", "Poses", "MjxParams", "MjxSceneParams", "compact"]
