"""`sensorseg_paper`: the fast paper scene (or any `Scene`) as a brax `Env`, and the
trained brax policy as a `Policy` for the shared evaluation harness.

Same layout as `envs.brax_soccer` (whose MJX scene is slow to import and to step):
`pipeline_state` is the scene's `SceneState`, one env step is one 33 ms tick.

- observation f32[m + 2k]: x1..x5 divided by `scene.feature_scale` (the width of each
  feature's nominal range), then the visibility flags, then the lost sides (-1 / +1).
- action f32[num_primitives]: the primitive is the argmax. brax 0.14.2's PPO has only
  continuous action distributions (`normal`, `tanh_normal`), so a continuous vector
  picks among the paper's 8 primitives; with PPO's sampling noise this is a stochastic
  choice among the 8, with `deterministic=True` the argmax of the mean.
- reward: `goal_reward` on the tick that scores, `out_reward` when the ball or the robot
  leaves the field (0 by default: only the goal is rewarded, like the paper's Q-learning),
  plus, optionally (`progress_reward`, paper scene only, 0 by default), that many times
  the metres the ball came closer to the goal centre in the tick (potential-based
  shaping from the true world state, for training only); done when the scene's trial
  ends (goal, out, or its own time-out).
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.scenes.base import BALL_OUT, GOAL, ROBOT_OUT, RUNNING, Scene
from sensorseg_jax.sensing.obs import Obs


def scaled_obs(obs: Obs, scale) -> jnp.ndarray:
    """The network input: features / scale, visibility flags, lost sides."""
    return jnp.concatenate(
        [
            obs.x / jnp.asarray(scale, jnp.float32),
            obs.visible.astype(jnp.float32),
            obs.side.astype(jnp.float32),
        ],
        axis=-1,
    )


def step_outcome(before, after, goal_reward: float, out_reward: float):
    """(reward, done, metrics) of one scene step; an absorbing terminal state earns nothing."""
    ended = (before.event == RUNNING) & (after.event != RUNNING)
    goal = ended & (after.event == GOAL)
    out = ended & ((after.event == BALL_OUT) | (after.event == ROBOT_OUT))
    reward = goal_reward * goal.astype(jnp.float32) + out_reward * out.astype(jnp.float32)
    metrics = {"goal": goal.astype(jnp.float32), "out": out.astype(jnp.float32)}
    return reward, (after.event != RUNNING).astype(jnp.float32), metrics


def brax_training_compat() -> None:
    """Let brax 0.14.2's trainers run on jax >= 0.10, which removed the public
    `jax.device_put_replicated` they call: expose jax's own (still shipped) function."""
    try:
        jax.device_put_replicated  # noqa: B018 (the attribute lookup is the test)
    except AttributeError:
        from jax._src.api import device_put_replicated

        jax.device_put_replicated = device_put_replicated


def engine_world(state):
    """The engine's own world of a scene state (under a memory wrapper, `scenes.memory`, the
    wrapped engine's): for the training-only shaping, which reads the true ball."""
    world = state.world
    return world.inner if hasattr(world, "inner") else world


class PaperBraxEnv(Env):
    """A `Scene` behind brax's `Env` interface (see the module docstring)."""

    def __init__(
        self,
        scene: Scene | None = None,
        params=None,
        observed_starts: bool = True,
        goal_reward: float = 1.0,
        out_reward: float = 0.0,
        progress_reward: float = 0.0,
    ):
        if scene is None:
            from sensorseg_jax.scenes.paper import PaperScene

            scene = PaperScene()
        self.scene = scene
        self.params = params if params is not None else scene.default_params()
        self.observed_starts = observed_starts
        self.goal_reward, self.out_reward = float(goal_reward), float(out_reward)
        self.progress_reward = float(progress_reward)
        if self.progress_reward and scene.name != "paper":
            raise ValueError(
                f"progress_reward={progress_reward} needs the paper scene's ball_xy; scene is {scene.name!r}"
            )
        self.scale = np.asarray(scene.feature_scale, np.float32)
        if self.scale.shape != (scene.obs_dim,) or np.any(self.scale <= 0):
            raise ValueError(
                f"scene.feature_scale={self.scale} must be {scene.obs_dim} positive widths"
            )

    def observe(self, obs: Obs) -> jnp.ndarray:
        return scaled_obs(obs, self.scale)

    # --- brax Env -------------------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        s = self.scene.reset(rng, self.params, self.observed_starts)
        zero = jnp.float32(0.0)
        return State(
            pipeline_state=s,
            obs=self.observe(s.obs),
            reward=zero,
            done=zero,
            metrics={"goal": zero, "out": zero},
            info={"event": s.event, "ticks": s.t},
        )

    def step(self, state: State, action: jax.Array) -> State:
        s0 = state.pipeline_state
        s = self.scene.step(s0, jnp.argmax(action[: self.scene.num_primitives]), self.params)
        reward, done, metrics = step_outcome(s0, s, self.goal_reward, self.out_reward)
        if self.progress_reward:
            goal_xy = jnp.array([0.0, 0.5 * self.params.field_size])
            w0, w1 = engine_world(s0), engine_world(s)
            closer = jnp.linalg.norm(w0.ball_xy - goal_xy) - jnp.linalg.norm(w1.ball_xy - goal_xy)
            reward = reward + jnp.where(s0.event == RUNNING, self.progress_reward * closer, 0.0)
        return state.replace(
            pipeline_state=s,
            obs=self.observe(s.obs),
            reward=reward,
            done=done,
            metrics=metrics,
            info={**state.info, "event": s.event, "ticks": s.t},
        )

    @property
    def observation_size(self) -> int:
        return self.scene.obs_dim + 2 * self.scene.num_objects

    @property
    def action_size(self) -> int:
        return self.scene.num_primitives

    @property
    def backend(self) -> str:
        return "jax"

    @property
    def dt(self):
        return self.params.tick


@pytree_dataclass
class BraxPolicy:
    """A brax-trained policy (`make_policy(params, deterministic)`) run by the shared harness.

    `encode` maps the scene's `Obs` to the network input the env gave during training;
    the primitive is the argmax of the action vector, chosen every `action_repeat` ticks
    and held in between, as brax's `EpisodeWrapper(action_repeat)` did in training.
    """

    params: Any  # (normalizer, policy) from ppo.train
    make_policy: Callable = static()
    encode: Callable = static()
    num_primitives: int = static()
    action_repeat: int = static(default=1)
    deterministic: bool = static(default=True)

    def init(self, obs):
        return (jnp.int32(0), jnp.int32(0))  # (held primitive, ticks left to hold it)

    def act(self, carry, obs, key):
        held, left = carry
        action, _ = self.make_policy(self.params, deterministic=self.deterministic)(
            self.encode(obs), key
        )
        fresh = left == 0
        primitive = jnp.where(fresh, jnp.argmax(action[: self.num_primitives]), held).astype(
            jnp.int32
        )
        return primitive, (
            primitive,
            jnp.where(fresh, self.action_repeat - 1, left - 1).astype(jnp.int32),
        )


__all__ = ["PaperBraxEnv", "BraxPolicy", "brax_training_compat", "scaled_obs", "step_outcome"]
