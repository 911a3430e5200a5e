"""`sensorseg_soccer`: the MJX soccer scene as a brax `Env`, for brax's own trainers.

A thin wrapper, not a second simulator: `pipeline_state` is the scene's `SceneState`
(its `world` holds the `mjx.Data`), one env step is one 33 ms tick of `MjxScene`.

- observation f32[9]: x1..x5 divided by each feature's nominal half-range (so about
  [-1, 1]), then the two visibility flags, then the two lost sides (-1 / +1).
- action, `action_mode="primitives"` (default): f32[8], the primitive is the argmax
  (a continuous-action trainer such as PPO picks among the paper's 8 primitives);
  `action_mode="wheels"`: f32[2] in [-1, 1], the (left, right) wheel commands in
  units of max_speed (clipped).
- reward: +1 on a goal, -1 when the ball or the robot leaves the field, else 0;
  done when the scene's trial ends (goal, out, or its own time-out).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

from sensorseg_jax.scenes.base import BALL_OUT, GOAL, ROBOT_OUT, RUNNING
from sensorseg_jax.scenes.mjx_scene import MjxScene
from sensorseg_jax.sensing.obs import Obs

ACTION_MODES = ("primitives", "wheels")


def obs_vector(obs: Obs, feature_ranges) -> jnp.ndarray:
    scale = jnp.array([max(abs(lo), abs(hi)) for lo, hi in feature_ranges], jnp.float32)
    return jnp.concatenate(
        [obs.x / scale, obs.visible.astype(jnp.float32), obs.side.astype(jnp.float32)]
    )


class SensorsegSoccer(Env):
    """The MJX soccer scene behind brax's `Env` interface (see the module docstring)."""

    def __init__(
        self,
        action_mode: str = "primitives",
        standin: bool = False,
        params=None,
        observed_starts: bool = True,
        scene: MjxScene | None = None,
    ):
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode={action_mode!r}; choose one of {ACTION_MODES}")
        self.scene = scene or MjxScene(params=params, standin=standin)
        self.params = params if params is not None else self.scene.default_params()
        self.action_mode = action_mode
        self.observed_starts = observed_starts

    # --- brax Env -------------------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        s = self.scene.reset(rng, self.params, self.observed_starts)
        zero = jnp.float32(0.0)
        return State(
            pipeline_state=s,
            obs=obs_vector(s.obs, self.scene.feature_ranges),
            reward=zero,
            done=zero,
            metrics={"goal": zero, "out": zero},
            info={"event": s.event, "ticks": s.t},
        )

    def step(self, state: State, action: jax.Array) -> State:
        s0 = state.pipeline_state
        if self.action_mode == "primitives":
            s = self.scene.step(s0, jnp.argmax(action[: self.scene.num_primitives]), self.params)
        else:
            command = jnp.clip(action[:2], -1.0, 1.0) * self.params.max_speed
            s = self.scene.step_command(s0, command, self.params)
        ended = (s0.event == RUNNING) & (s.event != RUNNING)
        goal = ended & (s.event == GOAL)
        out = ended & ((s.event == BALL_OUT) | (s.event == ROBOT_OUT))
        reward = goal.astype(jnp.float32) - out.astype(jnp.float32)
        return state.replace(
            pipeline_state=s,
            obs=obs_vector(s.obs, self.scene.feature_ranges),
            reward=reward,
            done=(s.event != RUNNING).astype(jnp.float32),
            metrics={"goal": goal.astype(jnp.float32), "out": out.astype(jnp.float32)},
            info={**state.info, "event": s.event, "ticks": s.t},
        )

    @property
    def observation_size(self) -> int:
        return self.scene.obs_dim + 2 * self.scene.num_objects

    @property
    def action_size(self) -> int:
        return self.scene.num_primitives if self.action_mode == "primitives" else 2

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self):
        return self.params.tick


__all__ = ["SensorsegSoccer", "obs_vector", "ACTION_MODES"]
