"""Params: validation with errors naming the value, and sweeps as a vmap over params."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.params import (
    CameraParams,
    GridParams,
    ParamError,
    SoccerParams,
    check_batch_size,
)
from sensorseg_jax.scenes import make_scene
from sensorseg_jax.scenes.paper import PaperScene


def test_defaults_are_valid_and_are_the_papers():
    p = SoccerParams().validate()
    assert (p.field_size, p.goal_width, p.goal_height) == (3.0, 0.9, 0.23)
    assert (p.robot_width, p.robot_length, p.ball_diameter) == (0.31, 0.45, 0.09)
    assert (p.max_speed, p.max_turn_rate, p.ball_decay, p.tick) == (1.1, 4.8, 0.8, 0.033)
    assert (p.camera.image_width, p.camera.image_height, p.camera.fov_deg) == (512.0, 480.0, 36.0)
    assert float(p.camera.focal_px) == pytest.approx(256 / np.tan(np.deg2rad(18)), rel=1e-6)
    GridParams().validate()


@pytest.mark.parametrize(
    "field,value",
    [
        ("field_size", -3.0),
        ("goal_width", 0.0),
        ("robot_width", -0.31),
        ("robot_length", -1.0),
        ("ball_diameter", -0.09),
        ("max_speed", 0.0),
        ("tick", -0.033),
        ("motor_lag", -0.1),
    ],
)
def test_negative_sizes_are_rejected_naming_the_field(field, value):
    with pytest.raises(ParamError, match=rf"{field}={value}"):
        SoccerParams(**{field: value}).validate()


def test_other_soccer_ranges():
    for kw, name in (
        (dict(ball_decay=1.5), "ball_decay"),
        (dict(image_delay_ticks=2), "image_delay_ticks"),
        (dict(trial_ticks=0), "trial_ticks"),
        (dict(start_margin=-0.1), "start_margin"),
        (dict(substeps=0), "substeps"),
        (dict(max_speed=float("nan")), "max_speed"),
        (dict(camera=CameraParams(fov_deg=200.0)), "camera.fov_deg"),
        (dict(camera=CameraParams(image_width=-1.0)), "camera.image_width"),
    ):
        with pytest.raises(ParamError, match=name):
            SoccerParams(**kw).validate()


def test_turn_per_substep_is_bounded():
    with pytest.raises(ParamError, match="substeps"):
        SoccerParams(max_turn_rate=40.0, tick=0.1, substeps=2).validate()
    SoccerParams(max_turn_rate=40.0, tick=0.1, substeps=4).validate()


def test_field_smaller_than_the_robot():
    with pytest.raises(ParamError, match=r"field_size=0\.4"):
        SoccerParams(field_size=0.4, goal_width=0.3).validate()
    with pytest.raises(ParamError, match="goal_width"):
        SoccerParams(goal_width=3.5).validate()
    with pytest.raises(ParamError, match="goal_radius"):
        GridParams(size=8.0).validate()
    with pytest.raises(ParamError, match=r"step=-1\.0"):
        GridParams(step=-1.0).validate()


def test_unknown_primitive_set_names_the_value():
    with pytest.raises(ParamError, match="'nope'"):
        PaperScene(primitive_set="nope")
    with pytest.raises(ParamError, match="'nope'"):
        make_scene("paper", primitive_set="nope")
    with pytest.raises(ParamError, match="'nope'"):
        SoccerParams(primitive_set="nope").validate()


def test_unknown_scene_names_the_value():
    with pytest.raises(ParamError, match="'soccer3d'"):
        make_scene("soccer3d")


@pytest.mark.parametrize("value", [0, -4, 2.5, True, "8"])
def test_batch_size_must_be_a_positive_int(value):
    with pytest.raises(ParamError, match=rf"num_envs={value!r}"):
        check_batch_size("num_envs", value)


def test_batch_size_accepts_ints():
    assert check_batch_size("num_envs", 16) == 16
    assert check_batch_size("num_envs", np.int64(3)) == 3


def test_validate_skips_tracers():
    """Validation inside jit must not fail on tracers (the values are checked outside)."""

    @jax.jit
    def f(speed):
        return SoccerParams(max_speed=speed).validate().max_speed * 2

    assert float(f(1.0)) == 2.0


def _stack(params):
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *params)


def test_vmap_over_params_gives_the_per_param_result():
    scene = make_scene("paper")
    speeds = [0.5, 1.1, 2.0]
    plist = [SoccerParams(max_speed=s) for s in speeds]
    batch = _stack(plist)
    start = scene.state_at([0.0, 0.0], 0.3, [1.0, -1.0], plist[0])
    states = jax.tree.map(lambda a: jnp.stack([a] * 3), start)
    forward = scene.primitive_names.index("forward")
    step = jax.jit(jax.vmap(scene.step, in_axes=(0, None, 0)))
    one = jax.jit(scene.step)
    singles = [start] * 3
    for _ in range(20):
        states = step(states, forward, batch)
        singles = [one(s, forward, p) for s, p in zip(singles, plist)]
    for i, s in enumerate(singles):
        for a, b in zip(jax.tree.leaves(s), jax.tree.leaves(jax.tree.map(lambda x: x[i], states))):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-6, atol=1e-6)
    # And the rows really differ: distance grows with max_speed.
    dist = np.linalg.norm(np.asarray(states.world.robot_xy), axis=1)
    assert dist[0] < dist[1] < dist[2]
    assert dist[2] == pytest.approx(dist[0] * 4.0, rel=1e-4)  # kinematics are linear in speed
