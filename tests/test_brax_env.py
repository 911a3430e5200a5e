"""`sensorseg_soccer`: registered with brax on `import sensorseg_jax`, and brax's own
training wrappers (vmap, episode length, auto-reset) run it jitted on a batch."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sensorseg_jax  # noqa: F401  (registers the env with brax)


def test_get_environment_works_after_importing_the_package_in_either_order():
    for code in ("import sensorseg_jax, brax.envs", "import brax.envs, sensorseg_jax"):
        check = (
            f"{code}\nimport sys\nassert 'sensorseg_soccer' in brax.envs._envs\n"
            "from sensorseg_jax.envs import make_env\n"
            "assert brax.envs._envs['sensorseg_soccer'] is make_env"
        )
        subprocess.run([sys.executable, "-c", check], check=True, capture_output=True)
    out = subprocess.run(
        [sys.executable, "-c", "import sensorseg_jax, sys; print('brax' in sys.modules)"],
        check=True,
        capture_output=True,
        text=True,
    )
    assert out.stdout.strip() == "False"  # importing the package does not import brax


def test_sizes_and_bad_action_mode():
    import brax.envs

    env = brax.envs.get_environment("sensorseg_soccer")
    assert env.observation_size == 9 and env.action_size == 8 and env.backend == "mjx"
    wheels = brax.envs.get_environment("sensorseg_soccer", action_mode="wheels", scene=env.scene)
    assert wheels.action_size == 2
    with pytest.raises(ValueError, match="action_mode"):
        brax.envs.get_environment("sensorseg_soccer", action_mode="joystick", scene=env.scene)


@pytest.mark.slow
def test_jitted_reset_and_step_on_a_batch_with_brax_training_wrappers():
    import brax.envs
    from brax.envs.wrappers import training

    env = training.wrap(brax.envs.get_environment("sensorseg_soccer"), episode_length=3)
    batch = 4
    reset = jax.jit(env.reset)
    step = jax.jit(env.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), batch))
    assert state.obs.shape == (batch, 9)
    assert np.all(np.asarray(state.obs[:, 5:7]) == 1.0)  # paper starts: ball and goal in view
    assert np.all(np.abs(np.asarray(state.obs[:, :5])) <= 1.5)
    start_xy = np.asarray(state.pipeline_state.world.data.qpos)
    actions = jnp.eye(8)[jnp.array([0, 1, 6, 7])]  # forward, backward, spin left, right
    for t in range(3):
        state = step(state, actions)
        assert state.obs.shape == (batch, 9) and state.reward.shape == (batch,)
        assert np.all(np.isfinite(np.asarray(state.obs)))
        assert set(np.unique(np.asarray(state.reward))) <= {-1.0, 0.0, 1.0}
        if t == 1:  # not yet reset: the primitives moved the robots
            assert not np.allclose(np.asarray(state.pipeline_state.world.data.qpos), start_xy)
    # The episode wrapper ended every episode at 3 steps (truncation) unless the trial ended.
    assert np.all(np.asarray(state.done) == 1.0)
    assert np.all(np.asarray(state.info["ticks"]) <= 3)
    moved = np.asarray(state.info["first_pipeline_state"].world.data.qpos) - start_xy
    assert np.allclose(moved, 0.0)  # auto-reset keeps each env's start
