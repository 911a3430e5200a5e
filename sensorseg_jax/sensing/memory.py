"""Memory in the sensor vector: what the robot keeps of an object it no longer sees.

The paper's robot keeps one memory, the side an object was lost to (`lost_side`, its
`Obs.side`). The paper sets the hidden-state problem aside; the ceiling ladder shows it caps
every memoryless map (docs/ceiling.md). One param, `MemoryConfig.kind`, picks what the sensor
vector carries besides the image features (docs/readings.md, "Memory"):

  lost_side      the paper's: x as the camera gives it (zeros out of view) and the lost side.
                 The default; the paper's rows keep it, bit for bit.
  last_seen      x of an object out of view is its last observed features, and its ticks
                 since seen are appended (x: m + k entries).
  efference      last_seen, plus the robot's own wheel commands (motor units -1 / 0 / +1,
                 left and right) summed since the object was lost (x: m + k + 2k entries).
                 What it commanded, not where that took it.
  odometry       the last sighting carried forward, tick by tick, by a motion model the robot
                 fits from its own experience (`OdometryModel`, `fit_odometry`): per primitive, a
                 linear map from an object's features to their change over one tick. x keeps its
                 m entries; the estimate runs on past the image edges (a ball lost to the left
                 reads x2 < -256 px), so every method's states cover lost views in the same space.
  dead_reckoned  the features of the true poses through a camera without image edges: the
                 scene's kinematics, which the paper's robot does not know. An upper rung only.

`Obs.visible` stays the camera's (an object out of view is lost, with its lost side, as in
the paper), so every method keeps its in-view states; what changes is x, whose entries of a
lost object now hold its memory: each method can build lost-view states over them (method 1:
`Method1Config.lost_views`; the grid: `GridQPolicy.memory_bins`). `remembered_is_seen` makes a
remembered object count as seen instead (the "no special case" reading: every method covers
lost views in the same space; measured, and worse: docs/readings.md, Memory).
Memory never reads the world's true state (except `dead_reckoned`, by definition); it reads
the camera's features and the primitives the robot sent. Pure per-env functions; `vmap`
batches them. The engine-generic wrapper is `scenes.memory.with_memory`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.params import ParamError
from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.sensing.obs import Obs

KINDS = ("lost_side", "last_seen", "efference", "odometry", "dead_reckoned")
KINEMATICS_FREE = ("last_seen", "efference", "odometry")  # a method's memory (not dead_reckoned)


@dataclasses.dataclass(frozen=True)
class MemoryConfig:
    """Which memory the sensor vector carries, and how the odometry model is fitted."""

    kind: str = "lost_side"
    # odometry: the robot's own experience for the fit, counted in the row's search ticks
    fit_envs: int = 1024  # random starts (both objects in view)
    fit_ticks: int = 96  # ticks of random primitives from each
    fit_hold: int = 8  # each random primitive is held this many ticks, as the methods hold them
    fit_settle: int = 3  # ... and a tick's change is fitted once it has been held this long
    ridge: float = 1e-3  # ridge of the least squares (in feature-range units)
    # carried features stay within `reach` half-widths of their nominal range's centre (and
    # above its low end where that is >= 0: sizes): x2 within +-4 x 270 px
    reach: float = 4.0
    remembered_is_seen: bool = False  # Obs.visible: seen or remembered (instead of the camera's)

    def validate(self) -> "MemoryConfig":
        if self.kind not in KINDS:
            raise ParamError(f"memory kind {self.kind!r} is unknown; the kinds: {', '.join(KINDS)}")
        for name in ("fit_envs", "fit_ticks", "fit_hold"):
            if int(getattr(self, name)) < 1:
                raise ParamError(f"memory {name}={getattr(self, name)!r} must be >= 1")
        if not 0 <= self.fit_settle < self.fit_hold:
            raise ParamError(f"memory fit_settle={self.fit_settle!r} must be in [0, fit_hold)")
        if not self.ridge > 0 or not self.reach >= 1:
            raise ParamError(
                f"memory ridge={self.ridge!r} must be > 0 and reach={self.reach!r} >= 1"
            )
        return self

    @property
    def fit_ticks_total(self) -> int:
        return int(self.fit_envs) * int(self.fit_ticks)


@pytree_dataclass
class MemoryState:
    """What the robot keeps between ticks (per env)."""

    x: jnp.ndarray  # f32[m] last seen (last_seen, efference) or estimated (odometry) features
    age: jnp.ndarray  # i32[k] ticks since each object was seen (0 in view)
    efference: jnp.ndarray  # f32[k, 2] wheel commands summed since each object was lost
    known: jnp.ndarray  # bool[k] seen at least once this trial
    in_view: jnp.ndarray  # bool[k] the camera's own flags now


@pytree_dataclass
class OdometryModel:
    """Per primitive, z(t+1) - z(t) = [z(t), 1] @ weights[p], z = x / scale, block-diagonal by
    object (an object's change reads only its own features)."""

    weights: jnp.ndarray  # f32[P, m + 1, m]
    scale: jnp.ndarray  # f32[m]
    low: jnp.ndarray  # f32[m] the estimate is kept within [low, high]
    high: jnp.ndarray
    ticks: int = static(0)  # experience the fit took (env-ticks)

    def predict(self, x, primitive):
        z = x / self.scale
        dz = jnp.concatenate([z, jnp.ones((1,), z.dtype)]) @ self.weights[primitive]
        return jnp.clip((z + dz) * self.scale, self.low, self.high)


def feature_objects(num_objects: int, obs_dim: int, given=None, name: str = "") -> np.ndarray:
    """Which object (index into Obs.visible) each feature belongs to (`given`: the scene's own)."""
    if given is not None:
        return np.asarray(given, np.int32)
    if num_objects == 1:
        return np.zeros(obs_dim, np.int32)
    if num_objects == 2 and obs_dim == 5:  # the soccer camera: ball x1, x2; goal x3..x5
        return np.array([0, 0, 1, 1, 1], np.int32)
    raise ParamError(
        f"scene {name!r}: cannot tell which of its {num_objects} objects each of its {obs_dim} "
        f"features belongs to; give it a `feature_objects` attribute"
    )


def extra_feature_names(kind: str, object_names) -> tuple[str, ...]:
    """Names of the entries a kind appends to x."""
    ages = tuple(f"{o} ticks since seen" for o in object_names)
    commands = tuple(f"{o} {w} wheel since lost" for o in object_names for w in ("left", "right"))
    return {"last_seen": ages, "efference": ages + commands}.get(kind, ())


def init_memory(obs: Obs) -> MemoryState:
    k = obs.visible.shape[-1]
    return MemoryState(
        x=obs.x,
        age=jnp.zeros(k, jnp.int32),
        efference=jnp.zeros((k, 2), jnp.float32),
        known=obs.visible,
        in_view=obs.visible,
    )


def step_memory(mem: MemoryState, obs: Obs, command, objects, carried=None) -> MemoryState:
    """One tick: `obs` is the camera's new observation, `command` f32[2] the wheel command the
    robot sent this tick, `carried` f32[m] the odometry (or dead-reckoned) features of this tick."""
    per_feature = obs.visible[objects]  # bool[m]
    held = mem.x if carried is None else carried
    x = jnp.where(per_feature, obs.x, jnp.where(mem.known[objects], held, 0.0))
    lost = ~obs.visible
    return MemoryState(
        x=x.astype(jnp.float32),
        age=jnp.where(lost, mem.age + 1, 0).astype(jnp.int32),
        efference=jnp.where(lost[:, None], mem.efference + command[None, :], 0.0).astype(
            jnp.float32
        ),
        known=mem.known | obs.visible,
        in_view=obs.visible,
    )


def sensed(kind: str, obs: Obs, mem: MemoryState, remembered_is_seen: bool = False) -> Obs:
    """The observation a method sees under `kind` (the camera's `obs` with `mem` applied)."""
    if kind == "lost_side":
        return obs
    x = mem.x
    if kind in ("last_seen", "efference"):
        x = jnp.concatenate([x, mem.age.astype(jnp.float32)])
    if kind == "efference":
        x = jnp.concatenate([x, mem.efference.reshape(-1)])
    return Obs(x=x, visible=mem.known if remembered_is_seen else obs.visible, side=obs.side)


def estimate_bounds(feature_ranges, reach: float):
    """[low, high] per feature for carried estimates (`MemoryConfig.reach`)."""
    lo, hi = (np.array(v, np.float32) for v in zip(*feature_ranges))
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return np.where(lo >= 0, lo, centre - reach * half), centre + reach * half


def fit_odometry_model(x0, x1, vis0, vis1, prim, valid, objects, scale, num_primitives, ridge):
    """Least squares per primitive and object over transitions (flat arrays, N rows):
    x0, x1 f32[N, m] features before / after a tick, vis0, vis1 bool[N, k], prim i32[N], valid bool[N].
    Returns weights f32[P, m + 1, m] (see `OdometryModel`) and the rows used per primitive."""
    num_obj = int(np.max(np.asarray(objects))) + 1
    objects, prim, valid, vis0, vis1 = map(jnp.asarray, (objects, prim, valid, vis0, vis1))
    scale = jnp.asarray(scale, jnp.float32)
    z0, z1 = x0 / scale, x1 / scale
    m = z0.shape[-1]

    def one(p, o):
        fmask = (objects == o).astype(jnp.float32)  # [m]
        rows = valid & (prim == p) & vis0[:, o] & vis1[:, o]
        w = rows.astype(jnp.float32)[:, None]
        zin = jnp.concatenate([z0 * fmask, jnp.ones_like(z0[:, :1])], axis=1)  # [N, m + 1]
        y = (z1 - z0) * fmask
        a = (zin * w).T @ zin + ridge * jnp.eye(m + 1)
        coef = jnp.linalg.solve(a, (zin * w).T @ y)
        return coef * fmask[None, :], jnp.sum(rows)

    ps = jnp.arange(num_primitives)
    out, used = jax.vmap(lambda p: jax.vmap(lambda o: one(p, o))(jnp.arange(num_obj)))(ps)
    return jnp.sum(out, axis=1), used


__all__ = [
    "KINDS",
    "KINEMATICS_FREE",
    "MemoryConfig",
    "MemoryState",
    "OdometryModel",
    "estimate_bounds",
    "extra_feature_names",
    "feature_objects",
    "fit_odometry_model",
    "init_memory",
    "sensed",
    "step_memory",
]
