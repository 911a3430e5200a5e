"""The `mujoco_c` scene: the MJX scene's MJCF stepped by C MuJoCo, behind the same JAX API.

On a CPU, MuJoCo's C library steps this small model several times faster than MJX.
This engine keeps everything of the `mjx` scene (it subclasses `MjxScene`: the same
MJCF from `mjcf.build_mjcf`, the same `MjxSceneParams`, primitives, rejection-sampled
starts, camera model with its one-tick delay and lost-side memory, sensor noise,
events) and replaces only the physics tick: `physics_tick` hands the env's state
(qpos, qvel, act) and wheel controls to `mujoco.rollout` through `jax.pure_callback`.

Batching: the scene is per env like every scene, and callers `vmap` it. The
callback uses `vmap_method="expand_dims"`, so a vmapped step crosses the JAX boundary
once per tick for the whole batch (any nesting of vmaps: the host flattens the batch
axes), and `mujoco.rollout` steps all envs on `threads` threads for the tick's
`physics.substeps` steps. Envs already terminal are sent with a NaN command and the
host skips them (`freeze_if_done` would discard their physics anyway), which saves
the finished lanes of `run_trials`' batched while loop.

Knobs: `MujocoCScene(params=None, standin=False, primitive_set=None, threads=None,
mjcf=None)`. `threads` defaults to the cores this process may use; `mjcf` (MJCF text
or a file path) runs an edited copy of the scene's model (it must keep the scene's
joint, body and contact-pair names; C MuJoCo features MJX lacks are fine). Errors
name the bad value: a thread count that is not an int >= 1, or an MJCF that MuJoCo
cannot load or that lacks the scene's names, raise `ParamError`.

Physics params: like MJX, the numbers in `mjcf.tunable_values` (timestep, friction,
ball damping and centre of mass, motor filter) follow the params passed to `step` and
may be traced or vmapped: each distinct set gets its own copy of the C model (cached),
and `mujoco.rollout` takes one model per env. Baked fields (geometry) must match the
params the scene was built with, as on MJX.

Differences from MJX, both small against the parity tolerance (see the tests): C
MuJoCo runs in float64 (the state is stored in float32 between ticks, like MJX's), and
each tick's first substep starts the constraint solver cold (`mujoco.rollout` takes a
warmstart in but gives none back; MJX carries `qacc_warmstart` across ticks).
"""

from __future__ import annotations

import copy
import functools
import os
import threading
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout

from sensorseg_jax.params import ParamError
from sensorseg_jax.pytree import is_concrete, pytree_dataclass
from sensorseg_jax.scenes import register_scene
from sensorseg_jax.scenes.mjcf import (
    MjxSceneParams,
    ModelIndex,
    apply_tunables,
    check_baked,
    tunable_values,
    wheel_targets,
)
from sensorseg_jax.scenes.mjx_scene import MjxScene

TUNABLE_KEYS = (
    "timestep",
    "filter_lag",
    "wheel_friction",
    "ball_friction",
    "ball_damping",
    "ball_com_offset",
)
# Names the engine reads or sets (ModelIndex, apply_tunables): an edited MJCF must keep them.
REQUIRED_NAMES = (
    (
        mujoco.mjtObj.mjOBJ_JOINT,
        (
            "robot_x",
            "robot_y",
            "robot_z",
            "robot_yaw",
            "ball_x",
            "ball_y",
            "ball_z",
            "ball_rot",
            "wheel_l",
            "wheel_r",
        ),
    ),
    (mujoco.mjtObj.mjOBJ_BODY, ("robot", "ball")),
    (
        mujoco.mjtObj.mjOBJ_PAIR,
        (
            "wheel_l_floor",
            "wheel_r_floor",
            "ball_floor",
            "ball_chassis",
            "ball_post_l",
            "ball_post_r",
        ),
    ),
)
MAX_MODEL_VARIANTS = 64  # distinct physics-param sets kept as C models


@pytree_dataclass
class CData:
    """The physics state of one env that C MuJoCo needs (float32 in JAX)."""

    qpos: jnp.ndarray
    qvel: jnp.ndarray
    act: jnp.ndarray


def default_threads() -> int:
    """Cores this process may run on (what XLA's CPU client uses too)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def check_threads(threads) -> int:
    threads = default_threads() if threads is None else threads
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ParamError(
            f"threads={threads!r} must be an int >= 1 (C MuJoCo rollout threads; "
            f"None: the {default_threads()} cores this process may use)"
        )
    return int(threads)


def load_model(mjcf: str | os.PathLike) -> mujoco.MjModel:
    """Compile MJCF text (starting with '<') or a file, with the scene's names checked."""
    text = isinstance(mjcf, str) and mjcf.lstrip().startswith("<")
    where = "the MJCF text" if text else f"the MJCF file {os.fspath(mjcf)!r}"
    try:
        model = (
            mujoco.MjModel.from_xml_string(mjcf)
            if text
            else mujoco.MjModel.from_xml_path(os.fspath(mjcf))
        )
    except ValueError as err:
        raise ParamError(f"mujoco_c: MuJoCo could not load {where}: {err}") from err
    missing = [
        name
        for kind, names in REQUIRED_NAMES
        for name in names
        if mujoco.mj_name2id(model, kind, name) < 0
    ]
    if missing:
        raise ParamError(
            f"mujoco_c: {where} lacks the soccer scene's {', '.join(missing)} "
            f"(build it from mjcf.build_mjcf and keep its names)"
        )
    nstate = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    if model.nu != 2 or nstate != 1 + model.nq + model.nv + model.na:
        raise ParamError(
            f"mujoco_c: {where} must have the two wheel actuators and no plugin or "
            f"history state (nu={model.nu}, state size {nstate})"
        )
    return model


def _tunable_vector(params: MjxSceneParams):
    values = tunable_values(params, jnp)
    return jnp.stack([jnp.asarray(values[k], jnp.float32) for k in TUNABLE_KEYS])


class MujocoCScene(MjxScene):
    """The `mujoco_c` scene (see the module docstring)."""

    name = "mujoco_c"

    def __init__(
        self,
        params: MjxSceneParams | None = None,
        standin: bool = False,
        primitive_set: str | None = None,
        threads: int | None = None,
        mjcf: str | os.PathLike | None = None,
    ):
        self.threads = check_threads(threads)
        super().__init__(params, standin, primitive_set)
        self.model = None  # no MJX model: C MuJoCo steps self.mj_model
        if mjcf is not None:
            self.mj_model = load_model(mjcf)
            apply_tunables(self.mj_model, tunable_values(self.params))  # params rule, as on MJX
            self.index = ModelIndex.of(self.mj_model)
            self._rest_qpos = self._settled_qpos()
        m = self.mj_model
        self.sizes = (m.nq, m.nv, m.na)
        self._nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        # One MjData per thread; a pool of 0 threads runs on the calling thread.
        self._datas = [mujoco.MjData(m) for _ in range(self.threads)]
        self._pool = rollout.Rollout(nthread=self.threads if self.threads > 1 else 0)
        self._lock = threading.Lock()
        base = np.asarray(jax.jit(_tunable_vector)(self.params), np.float32)
        self._variants = [(base, m)]
        # Host-side counters (diagnostics only): boundary crossings, env-ticks stepped by
        # C MuJoCo and skipped as terminal, seconds inside mujoco.rollout.
        self.stats = dict(calls=0, env_ticks=0, skipped=0, rollout_seconds=0.0)

    # --- state ----------------------------------------------------------------------
    def data_at(self, qpos, qvel) -> CData:
        return CData(qpos=qpos, qvel=qvel, act=jnp.zeros(self.mj_model.na, jnp.float32))

    # --- step -----------------------------------------------------------------------
    def physics_tick(self, data: CData, command, params: MjxSceneParams) -> CData:
        """One 33 ms tick on C MuJoCo under a paper wheel command (m/s); NaN: leave as is."""
        if is_concrete(params.field_size):
            check_baked(params, self.params)
        left, right = wheel_targets(command, params)
        ctrl = jnp.stack([left, right]).astype(jnp.float32)
        shapes = jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, jnp.float32), data)
        host = functools.partial(self._host_tick, int(params.physics.substeps))
        qpos, qvel, act = jax.pure_callback(
            host,
            (shapes.qpos, shapes.qvel, shapes.act),
            data.qpos,
            data.qvel,
            data.act,
            ctrl,
            _tunable_vector(params),
            vmap_method="expand_dims",
        )
        return CData(qpos=qpos, qvel=qvel, act=act)

    def step_command(self, state, command, params: MjxSceneParams):
        # A terminal env is kept as it is by freeze_if_done: a NaN command skips its physics.
        command = jnp.where(state.done, jnp.nan, jnp.asarray(command, jnp.float32))
        return super().step_command(state, command, params)

    # --- host side ------------------------------------------------------------------
    def _model_for(self, row: np.ndarray) -> mujoco.MjModel:
        """The C model whose tunables are `row` (float32 of `_tunable_vector`), cached."""
        for key, model in self._variants:
            if np.allclose(row, key, rtol=1e-6, atol=0.0):
                return model
        model = copy.deepcopy(self.mj_model)
        apply_tunables(model, dict(zip(TUNABLE_KEYS, row.astype(np.float64))))
        if len(self._variants) >= MAX_MODEL_VARIANTS:
            del self._variants[1]  # keep the scene's own model
        self._variants.append((row.copy(), model))
        return model

    def _models(self, tun: np.ndarray):
        """One model (all envs alike) or a list of one model per env."""
        if len(tun) == 1 or np.all(tun == tun[:1]):
            return self._model_for(tun[0])
        rows, inverse = np.unique(tun, axis=0, return_inverse=True)
        models = [self._model_for(r) for r in rows]
        return [models[k] for k in inverse.reshape(-1)]

    def _host_tick(self, substeps, qpos, qvel, act, ctrl, tun):
        """Numpy side of `physics_tick` over any leading batch axes (size 1: shared)."""
        arrays = [np.asarray(a) for a in (qpos, qvel, act, ctrl, tun)]
        lead = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
        n = int(np.prod(lead, dtype=np.int64))
        shared = arrays[4].reshape(-1, arrays[4].shape[-1])  # physics params: usually one set
        qpos, qvel, act, ctrl, tun = (
            np.broadcast_to(a, lead + a.shape[-1:]).reshape(n, a.shape[-1]) for a in arrays
        )
        nq, nv, na = self.sizes
        out = np.concatenate([qpos, qvel, act], axis=1).astype(np.float32)
        live = np.flatnonzero(np.all(np.isfinite(ctrl), axis=1))
        if live.size:
            state0 = np.zeros((live.size, self._nstate))  # time 0, qpos, qvel, act
            state0[:, 1:] = out[live]
            control = np.repeat(ctrl[live, None, :].astype(np.float64), substeps, axis=1)
            states = np.empty((live.size, substeps, self._nstate))
            with self._lock:  # the MjData and the model cache are shared by concurrent callbacks
                models = self._models(shared if len(shared) == 1 else tun[live])
                t0 = time.perf_counter()
                self._pool.rollout(models, self._datas, state0, control, state=states)
                self.stats["rollout_seconds"] += time.perf_counter() - t0
            out[live] = states[:, -1, 1:]
        with self._lock:
            self.stats["calls"] += 1
            self.stats["env_ticks"] += int(live.size)
            self.stats["skipped"] += n - int(live.size)
        split = np.split(out, [nq, nq + nv], axis=1)
        return tuple(part.reshape(lead + part.shape[-1:]) for part in split)


register_scene("mujoco_c", MujocoCScene)

__all__ = ["MujocoCScene", "CData", "check_threads", "default_threads", "load_model"]
