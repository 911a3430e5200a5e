"""Any engine with memory in its sensor vector (`sensing.memory`): one wrapper for all three.

    scene = with_memory(make_scene("paper"), MemoryConfig(kind="odometry"), key=key)

gives a `Scene` whose `Obs` carries the chosen memory; methods, rollouts and evaluation run on it
unchanged and never know which engine or memory runs. `lost_side` returns the engine itself
(the paper's rows stay bit-identical). `odometry` fits its motion model first, from the robot's
own random-primitive experience (`fit_odometry`); `MemoryScene.memory_ticks` counts it, and
each row adds it to its search ticks.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.params import ParamError, view_constants, widened
from sensorseg_jax.pytree import pytree_dataclass
from sensorseg_jax.scenes.base import RUNNING, Scene, SceneState, freeze_if_done
from sensorseg_jax.sensing import memory as MEM
from sensorseg_jax.sensing.camera import project_scene

# Nominal ranges of the appended entries (for feature scales: ridges, norms, plots).
AGE_RANGE = (0.0, 150.0)  # ticks since seen
COMMAND_RANGE = (-150.0, 150.0)  # summed wheel commands (motor units)
OBJECT_NAMES = ("ball", "goal")


@pytree_dataclass
class MemoryWorld:
    inner: Any  # the engine's own world
    camera: Any  # the engine's own Obs (the camera's features and lost sides)
    memory: MEM.MemoryState


class MemoryScene(Scene):
    """`inner` with `config.kind` memory (see the module docstring)."""

    def __init__(self, inner: Scene, config: MEM.MemoryConfig, model: MEM.OdometryModel | None):
        self.inner, self.config, self.memory_kind, self.model = inner, config, config.kind, model
        if self.memory_kind == "odometry" and model is None:
            raise ParamError("memory kind 'odometry' needs a fitted model (with_memory fits one)")
        self.name = inner.name
        self.primitive_names = tuple(inner.primitive_names)
        self.num_objects = inner.num_objects
        self.camera_objects = MEM.feature_objects(
            inner.num_objects, inner.obs_dim, getattr(inner, "feature_objects", None), inner.name
        )
        names = OBJECT_NAMES if inner.num_objects == 2 else tuple(map(str, range(self.num_objects)))
        extra = MEM.extra_feature_names(self.memory_kind, names[: self.num_objects])
        k = self.num_objects
        extra_objects = {
            "last_seen": list(range(k)),
            "efference": list(range(k)) + [o for o in range(k) for _ in range(2)],
        }.get(self.memory_kind, [])
        extra_ranges = {
            "last_seen": [AGE_RANGE] * k,
            "efference": [AGE_RANGE] * k + [COMMAND_RANGE] * 2 * k,
        }.get(self.memory_kind, [])
        self.feature_names = tuple(inner.feature_names) + extra
        self.feature_ranges = tuple(inner.feature_ranges) + tuple(extra_ranges)
        self.feature_objects = np.concatenate(
            [self.camera_objects, np.asarray(extra_objects, np.int32)]
        )
        self.wheel_table = jnp.asarray(_wheel_table(inner), jnp.float32)
        self.bounds = MEM.estimate_bounds(inner.feature_ranges, config.reach)

    @property
    def memory_ticks(self) -> int:
        """Env-ticks of experience the memory took before any method ran (the odometry fit)."""
        return 0 if self.model is None else int(self.model.ticks)

    def default_params(self):
        return self.inner.default_params()

    def prepare(self, params):
        return self.inner.prepare(params)

    # --- the wrapper ----------------------------------------------------------------
    def _wrap(self, s: SceneState) -> SceneState:
        mem = MEM.init_memory(s.obs)
        return SceneState(
            world=MemoryWorld(inner=s.world, camera=s.obs, memory=mem),
            obs=MEM.sensed(self.memory_kind, s.obs, mem, self.config.remembered_is_seen),
            event=s.event,
            t=s.t,
        )

    def _carried(self, state: SceneState, new: SceneState, primitive, params):
        mem = state.world.memory
        if self.memory_kind == "odometry":
            return self.model.predict(mem.x, primitive)
        if self.memory_kind == "dead_reckoned":
            seen = true_view(self.inner, new.world, params)
            per_feature = seen.visible[self.camera_objects]
            return jnp.clip(jnp.where(per_feature, seen.x, mem.x), *self.bounds)
        return None

    def reset(self, key, params, observed: bool = True) -> SceneState:
        return self._wrap(self.inner.reset(key, params, observed))

    def reset_batch(self, key, params, num_envs: int, observed: bool = True) -> SceneState:
        return jax.vmap(self._wrap)(self.inner.reset_batch(key, params, num_envs, observed))

    def step(self, state: SceneState, primitive, params) -> SceneState:
        w = state.world
        inner_state = SceneState(world=w.inner, obs=w.camera, event=state.event, t=state.t)
        new = self.inner.step(inner_state, primitive, params)
        carried = self._carried(state, new, primitive, params)
        command = self.wheel_table[primitive]
        mem = MEM.step_memory(w.memory, new.obs, command, self.camera_objects, carried)
        out = SceneState(
            world=MemoryWorld(inner=new.world, camera=new.obs, memory=mem),
            obs=MEM.sensed(self.memory_kind, new.obs, mem, self.config.remembered_is_seen),
            event=new.event,
            t=new.t,
        )
        return freeze_if_done(state, out)


def _wheel_table(scene) -> np.ndarray:
    table = getattr(scene, "wheel_table", None)
    if table is None:
        raise ParamError(
            f"scene {scene.name!r} has no wheel_table (the motor command of each primitive) "
            f"for the efference memory"
        )
    return np.asarray(table, np.float32)


def true_view(scene, world, params):
    """Ball and goal features of the true poses through the camera without image edges (its
    focal length kept): `dead_reckoned`, the upper rung."""
    poses = scene.poses(world) if hasattr(scene, "poses") else world
    if not all(hasattr(poses, f) for f in ("robot_xy", "theta", "ball_xy")):
        raise ParamError(f"scene {scene.name!r} has no robot and ball poses for dead_reckoned")
    derived = getattr(params, "derived", None)
    view = (
        derived.wide_view  # folded on the host (`prepare_soccer`)
        if derived is not None and derived.wide_view is not None
        else view_constants(
            params, widened(getattr(params, "observed_camera", params.camera), 179.0)
        )
    )
    return project_scene(poses.robot_xy, poses.theta, poses.ball_xy, params, view=view)


def fit_odometry(scene: Scene, params, config: MEM.MemoryConfig, key) -> MEM.OdometryModel:
    """The odometry model, fitted from the robot's own experience: `config.fit_envs` random
    starts (both objects in view), random primitives each held `config.fit_hold` ticks for
    `config.fit_ticks` ticks; a tick's feature change is fitted once its primitive has been held
    `config.fit_settle` ticks (the wheels have caught up). Reads only observations and the
    primitives sent: nothing of the scene's params or kinematics."""
    n, ticks, hold = int(config.fit_envs), int(config.fit_ticks), int(config.fit_hold)
    k_reset, k_prim = jax.random.split(key)
    runs = -(-ticks // hold)
    prims = jax.random.randint(k_prim, (runs, n), 0, scene.num_primitives)
    prims = jnp.repeat(prims, hold, axis=0)[:ticks]  # [T, n]
    held = (jnp.arange(ticks) % hold) >= config.fit_settle

    @jax.jit
    def collect(key, prims):
        start = scene.reset_batch(key, params, n)

        def tick(s, a):
            nxt = scene.step_batch(s, a, params)
            ok = (s.event == RUNNING) & (nxt.event == RUNNING)
            return nxt, (s.obs.x, nxt.obs.x, s.obs.visible, nxt.obs.visible, ok)

        _, out = jax.lax.scan(tick, start, prims)
        return out

    x0, x1, v0, v1, ok = collect(k_reset, prims)
    valid = ok & held[:, None]
    flat = lambda a: a.reshape((-1,) + a.shape[2:])  # noqa: E731
    objects = MEM.feature_objects(
        scene.num_objects, scene.obs_dim, getattr(scene, "feature_objects", None), scene.name
    )
    weights, _ = MEM.fit_odometry_model(
        flat(x0),
        flat(x1),
        flat(v0),
        flat(v1),
        jnp.broadcast_to(prims, ok.shape).reshape(-1),
        flat(valid),
        objects,
        jnp.asarray(scene.feature_scale),
        num_primitives=scene.num_primitives,
        ridge=config.ridge,
    )
    low, high = MEM.estimate_bounds(scene.feature_ranges, config.reach)
    return MEM.OdometryModel(
        weights=weights,
        scale=jnp.asarray(scene.feature_scale),
        low=jnp.asarray(low),
        high=jnp.asarray(high),
        ticks=n * ticks,
    )


def memory_key(seed: int):
    """The key of the memory's own experience (the odometry fit) for a run of `seed`: every
    row and experiment of that seed fits the same model."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), 0x3E3)


def with_memory(scene: Scene, config: MEM.MemoryConfig, params=None, key=None) -> Scene:
    """`scene` with `config.kind` memory; `lost_side` gives `scene` itself. `odometry` fits its
    model on `params` (the scene's default when None) from `key`."""
    config = config.validate()
    if config.kind == "lost_side":
        return scene
    model = None
    if config.kind == "odometry":
        if key is None:
            raise ParamError("memory kind 'odometry' fits its motion model: give with_memory a key")
        params = scene.default_params() if params is None else params
        model = fit_odometry(scene, params, config, key)
    return MemoryScene(scene, config, model)


__all__ = ["MemoryScene", "MemoryWorld", "fit_odometry", "memory_key", "true_view", "with_memory"]
