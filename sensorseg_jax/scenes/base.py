"""The scene interface every engine satisfies; methods are written once against it.

A scene is a stateless object with static facts (primitive count, observation size)
and three pure per-env functions, batched by the caller with `vmap`:

    reset(key, params, observed=True) -> SceneState   random trial start
    step(state, primitive, params)    -> SceneState   one 33 ms tick
    default_params()                  -> params pytree

`SceneState` holds the engine's own `world` pytree next to what every method needs:
the (delayed) observation, the event and the tick count. A terminal state is
absorbing: stepping it returns it unchanged.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.sensing.obs import Obs

# Events (int32). RUNNING is the only non-terminal one.
RUNNING, GOAL, BALL_OUT, ROBOT_OUT, TIMEOUT = 0, 1, 2, 3, 4
EVENT_NAMES = ("running", "goal", "ball_out", "robot_out", "timeout")


@pytree_dataclass
class SceneState:
    world: Any  # engine-specific pytree
    obs: Obs  # what the robot sees now (one tick late by default)
    event: jnp.ndarray  # i32, one of the event codes above
    t: jnp.ndarray  # i32 ticks since the trial started

    @property
    def done(self):
        return self.event != RUNNING


class Scene:
    """Base class: subclasses set the class attributes and implement the three functions."""

    name: str = "scene"
    primitive_names: Sequence[str] = ()
    feature_names: Sequence[str] = ()
    feature_ranges: Sequence[tuple[float, float]] = ()  # nominal (low, high) per feature
    num_objects: int = 1  # entries of Obs.visible
    memory_kind: str = "lost_side"  # what x holds of a lost object (scenes.memory.with_memory)

    @property
    def num_primitives(self) -> int:
        return len(self.primitive_names)

    @property
    def obs_dim(self) -> int:
        return len(self.feature_names)

    @property
    def feature_scale(self) -> np.ndarray:
        """Width of each feature's nominal range (for regularisers and norms)."""
        return np.array([hi - lo for lo, hi in self.feature_ranges], np.float32)

    def default_params(self):
        raise NotImplementedError

    def prepare(self, params):
        """`params` ready to be passed traced into a jitted function: what the scene derives
        from them alone, computed once on the host, so that the traced call gives what the
        same params closed over as Python floats give, bit for bit (`params.prepare_soccer`)."""
        return params

    def reset(self, key, params, observed: bool = True) -> SceneState:
        raise NotImplementedError

    def step(self, state: SceneState, primitive, params) -> SceneState:
        raise NotImplementedError

    # Batched conveniences: the same functions over a leading env axis.
    def reset_batch(self, key, params, num_envs: int, observed: bool = True) -> SceneState:
        keys = jax.random.split(key, num_envs)
        return jax.vmap(lambda k: self.reset(k, params, observed))(keys)

    def step_batch(self, states: SceneState, primitives, params) -> SceneState:
        return jax.vmap(lambda s, a: self.step(s, a, params))(states, primitives)


def jit_over_params(scene: Scene, params, fn, name: str | None = None):
    """`jax.jit(fn)` called as `call(*args) -> fn(params, *args)`, with the params passed traced
    (`scene.prepare`d) rather than closed over: every value of the world's params compiles the
    same program, so a sweep over them compiles once (and the persistent cache serves the next
    process), with the same bits as the params closed over. `name` names the program in compile
    logs (`JAX_LOG_COMPILES=1`) and profiles, where a lambda would read `jit(<lambda>)`."""
    if name is not None:
        inner = fn

        def fn(*args):
            return inner(*args)

        fn.__name__ = fn.__qualname__ = name
    jitted = jax.jit(fn)
    prepared = scene.prepare(params)
    return lambda *args: jitted(prepared, *args)


def pooled_rejection(draw, accept, key, num: int, proposals: int):
    """`num` iid draws of `draw(key)` conditioned on `accept(sample)`, `proposals` at a time.

    Exactly the distribution of per-env rejection sampling, but without the vmapped
    `while_loop` that makes every env wait for the unluckiest one: each round draws
    a flat batch of candidates and keeps the accepted ones in order.
    """
    like = draw(key)
    buf = jax.tree.map(lambda a: jnp.zeros((num,) + a.shape, a.dtype), like)

    def body(carry):
        k, buf, count = carry
        k, sub = jax.random.split(k)
        cands = jax.vmap(draw)(jax.random.split(sub, proposals))
        ok = jax.vmap(accept)(cands)
        pos = count + jnp.cumsum(ok) - 1
        dst = jnp.where(ok & (pos < num), pos, num)  # index `num` is dropped
        buf = jax.tree.map(lambda b, c: b.at[dst].set(c, mode="drop"), buf, cands)
        return k, buf, count + jnp.sum(ok)

    _, buf, _ = jax.lax.while_loop(lambda c: c[2] < num, body, (key, buf, jnp.int32(0)))
    return buf


def freeze_if_done(old: SceneState, new: SceneState) -> SceneState:
    """Keep terminal states absorbing (select per leaf)."""
    return jax.tree.map(lambda a, b: jnp.where(old.done, a, b), old, new)


def timeout_event(event, t, trial_ticks):
    return jnp.where((event == RUNNING) & (t >= trial_ticks), TIMEOUT, event).astype(jnp.int32)


__all__ = [
    "Scene",
    "SceneState",
    "RUNNING",
    "GOAL",
    "BALL_OUT",
    "ROBOT_OUT",
    "TIMEOUT",
    "EVENT_NAMES",
    "freeze_if_done",
    "jit_over_params",
    "pooled_rejection",
    "timeout_event",
    "static",
]
