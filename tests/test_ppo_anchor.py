"""`envs.paper_brax` (the paper scene as a brax env, brax policies in the shared harness)
and the `experiments.ppo_anchor` pipeline end to end."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.envs.paper_brax import BraxPolicy, PaperBraxEnv
from sensorseg_jax.scenes.base import GOAL, RUNNING


def test_registered_with_brax():
    import brax.envs

    import sensorseg_jax  # noqa: F401

    env = brax.envs.get_environment("sensorseg_paper", out_reward=-1.0)
    assert isinstance(env, PaperBraxEnv) and env.out_reward == -1.0 and env.backend == "jax"


def test_jitted_reset_and_step_on_a_batch_match_the_scene():
    from brax.envs.wrappers import training

    env = PaperBraxEnv()
    wrapped = training.wrap(env, episode_length=5, action_repeat=1)
    batch = 8
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    assert state.obs.shape == (batch, env.observation_size) == (batch, 9) and env.action_size == 8
    assert np.all(np.asarray(state.obs[:, 5:7]) == 1.0)  # paper starts: ball and goal in view
    scale = env.scene.feature_scale
    assert np.allclose(
        np.asarray(state.obs[:, :5]) * scale, np.asarray(state.pipeline_state.obs.x), atol=1e-5
    )
    primitives = jnp.arange(batch) % 8
    actions = jax.nn.one_hot(primitives, 8) + 0.1 * jax.random.normal(
        jax.random.PRNGKey(1), (batch, 8)
    )
    after = jax.jit(wrapped.step)(state, actions)
    expect = jax.jit(env.scene.step_batch)(
        state.pipeline_state, jnp.argmax(actions, -1), env.params
    )
    assert np.allclose(
        np.asarray(after.pipeline_state.world.robot_xy), np.asarray(expect.world.robot_xy)
    )
    assert np.allclose(
        np.asarray(after.obs), np.asarray(jax.vmap(env.observe)(expect.obs)), atol=1e-6
    )
    assert not np.allclose(
        np.asarray(after.pipeline_state.world.robot_xy),
        np.asarray(state.pipeline_state.world.robot_xy),
    )
    assert np.all(np.asarray(after.reward) == 0.0) and np.all(np.asarray(after.info["ticks"]) == 1)


def test_goal_pays_once_and_ends_the_episode():
    env = PaperBraxEnv(out_reward=-0.5)
    half = 0.5 * env.params.field_size
    s = env.scene.state_at(
        (0.0, -half + 0.3), 0.5 * np.pi, (0.0, half - 0.02), env.params, ball_vel=(0.0, 3.0)
    )
    state = env.reset(jax.random.PRNGKey(0)).replace(pipeline_state=s, obs=env.observe(s.obs))
    step = jax.jit(env.step)
    first = step(state, jnp.zeros(8))
    assert int(first.pipeline_state.event) == GOAL
    assert (
        float(first.reward) == 1.0
        and float(first.done) == 1.0
        and float(first.metrics["goal"]) == 1.0
    )
    again = step(first, jnp.zeros(8))  # terminal states are absorbing and pay nothing
    assert float(again.reward) == 0.0 and float(again.done) == 1.0
    # Ball driven out over the side line: the out reward, once.
    s = env.scene.state_at((0.0, 0.0), 0.0, (half - 0.02, 0.0), env.params, ball_vel=(3.0, 0.0))
    out = step(state.replace(pipeline_state=s, obs=env.observe(s.obs)), jnp.zeros(8))
    assert int(out.pipeline_state.event) not in (RUNNING, GOAL)
    assert float(out.reward) == -0.5 and float(out.done) == 1.0


def test_progress_shaping_pays_the_metres_the_ball_comes_closer():
    env = PaperBraxEnv(progress_reward=2.0)
    s = env.scene.state_at((0.0, -0.5), 0.0, (0.3, 0.0), env.params, ball_vel=(0.0, 1.0))
    state = env.reset(jax.random.PRNGKey(0)).replace(pipeline_state=s, obs=env.observe(s.obs))
    after = jax.jit(env.step)(state, jnp.zeros(8))
    goal = np.array([0.0, 0.5 * env.params.field_size])
    closer = np.linalg.norm(np.asarray(s.world.ball_xy) - goal) - np.linalg.norm(
        np.asarray(after.pipeline_state.world.ball_xy) - goal
    )
    assert closer > 0.01 and np.isclose(float(after.reward), 2.0 * closer, rtol=1e-4)
    assert float(PaperBraxEnv().step(state, jnp.zeros(8)).reward) == 0.0  # off by default


def test_brax_policy_holds_its_primitive_for_action_repeat_ticks():
    env = PaperBraxEnv()
    make_policy = lambda params, deterministic=True: (  # noqa: E731
        lambda obs, key: (jax.random.normal(key, (8,)) + 0 * obs.sum(), {})
    )
    policy = BraxPolicy(
        params=(), make_policy=make_policy, encode=env.observe, num_primitives=8, action_repeat=3
    )
    s = env.scene.reset(jax.random.PRNGKey(0), env.params)
    carry = policy.init(s.obs)
    act = jax.jit(policy.act)
    chosen = []
    for t in range(9):
        p, carry = act(carry, s.obs, jax.random.PRNGKey(t))
        chosen.append(int(p))
    blocks = np.array(chosen).reshape(3, 3)
    assert np.all(blocks == blocks[:, :1])  # constant within each 3-tick block
    fresh = [int(jnp.argmax(jax.random.normal(jax.random.PRNGKey(t), (8,)))) for t in (0, 3, 6)]
    assert list(blocks[:, 0]) == fresh  # re-chosen at ticks 0, 3, 6


@pytest.mark.slow
def test_smoke_run_writes_the_results(tmp_path):
    from experiments import ppo_anchor

    ppo_anchor.main(["--smoke", "--out", str(tmp_path)])
    d = json.loads((tmp_path / "results.json").read_text())
    for key in (
        "success_rate",
        "success_ci95",
        "search_ticks",
        "wall_seconds",
        "ppo_config",
        "learning",
        "trials",
    ):
        assert key in d, key
    cfg = ppo_anchor.PPOConfig.smoke()
    assert d["trials"] == cfg.trials and d["ppo_config"]["num_timesteps"] == cfg.num_timesteps
    assert d["search_ticks"] >= cfg.num_timesteps
    lo, hi = d["success_ci95"]
    assert 0.0 <= lo <= d["success_rate"] <= hi <= 1.0
    curve = d["learning"]["learning_curve"]
    assert len(curve) == cfg.num_evals and curve[0]["ticks"] == 0
    assert [c["ticks"] for c in curve] == sorted(c["ticks"] for c in curve) and curve[-1][
        "ticks"
    ] == d["search_ticks"]
    assert (tmp_path / "ppo_vs_table1.png").stat().st_size > 1000


def test_fov_sets_the_paper_scenes_camera_and_only_there():
    from experiments import ppo_anchor
    from sensorseg_jax.params import ParamError

    env, _, params, _ = ppo_anchor.make_env("paper", ppo_anchor.PPOConfig(fov_deg=65.0))
    assert params.camera.fov_deg == 65.0 and env.params.camera.fov_deg == 65.0
    _, _, default, _ = ppo_anchor.make_env("paper", ppo_anchor.PPOConfig())
    assert default.camera.fov_deg == 36.0
    with pytest.raises(ParamError, match="--fov applies to the paper scene"):
        ppo_anchor.make_env("mjx", ppo_anchor.PPOConfig(fov_deg=65.0))


def test_the_ppo_observation_carries_the_memory():
    """`--memory KIND` (issue 23): the policy observes the memory scene's vector (last_seen: 5
    features + 2 ages, then the flags and sides), and the training-only shaping still reads the
    engine's true ball under the wrapper. Catches: the memory left out of the env, the shaping
    reading the wrapper's world."""
    from experiments import ppo_anchor

    cfg = ppo_anchor.PPOConfig.smoke()
    cfg = cfg.__class__(**{**cfg.__dict__, "memory": "last_seen", "progress_reward": 1.0})
    env, scene, params, encode = ppo_anchor.make_env("paper", cfg, seed=0)
    assert env.observation_size == 7 + 4 and scene.memory_kind == "last_seen"
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    after = jax.jit(env.step)(state, jnp.zeros(8))
    assert after.obs.shape == (11,) and np.isfinite(float(after.reward))
    np.testing.assert_allclose(np.asarray(encode(after.pipeline_state.obs)), np.asarray(after.obs))
