"""Memory in the sensor vector (`sensing.memory`, `scenes.memory`): each kind switches what it
documents. The mutation each test catches is named in its docstring."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes import make_scene
from sensorseg_jax.scenes.memory import MemoryScene, fit_odometry, with_memory
from sensorseg_jax.sensing import memory as MEM

SPIN_LEFT, SPIN_RIGHT, FORWARD = 6, 7, 0
MIRROR_PRIMITIVE = np.array([0, 1, 3, 2, 5, 4, 7, 6])  # left <-> right
MIRROR_X = np.array([1.0, -1.0, 1.0, -1.0, -1.0], np.float32)  # x2, x4, x5 change sign


@pytest.fixture(scope="module")
def paper():
    scene = make_scene("paper")
    return scene, scene.default_params()


def walk(scene, params, state, primitives):
    step = jax.jit(lambda s, a: scene.step(s, a, params))
    out = [state]
    for a in primitives:
        out.append(step(out[-1], jnp.int32(a)))
    return out


def start(scene, params, robot=(0.0, 0.0), theta=np.pi / 2, ball=(0.15, 0.6)):
    inner = scene.inner if isinstance(scene, MemoryScene) else scene
    s = inner.state_at(robot, theta, ball, params)
    return scene._wrap(s) if isinstance(scene, MemoryScene) else s


def symmetric_model(scene):
    """A hand-made odometry model that is mirror-symmetric: spin left moves x2 and x4 right by
    60 px a tick, spin right moves them left, every other primitive nothing."""
    m = scene.obs_dim
    w = np.zeros((scene.num_primitives, m + 1, m), np.float32)
    scale = np.asarray(scene.feature_scale)
    for p, sign in ((SPIN_LEFT, 1.0), (SPIN_RIGHT, -1.0)):
        w[p, m, 1] = sign * 60.0 / scale[1]
        w[p, m, 3] = sign * 60.0 / scale[3]
    low, high = MEM.estimate_bounds(scene.feature_ranges, 4.0)
    return MEM.OdometryModel(
        weights=jnp.asarray(w),
        scale=jnp.asarray(scale),
        low=jnp.asarray(low),
        high=jnp.asarray(high),
    )


def test_lost_side_is_the_engine_itself(paper):
    """lost_side (the paper's) returns the scene unchanged, so its rows stay bit-identical.
    Catches: a wrapper on lost_side (any change to the paper's Obs or its starts)."""
    scene, params = paper
    same = with_memory(scene, MEM.MemoryConfig())
    assert same is scene
    a = ev.make_starts(scene, params, 64, 3)
    b = ev.make_starts(same, params, 64, 3)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_memory_starts_are_the_same_poses(paper):
    """A memory scene's starts are the engine's starts (the same poses, the same first view).
    Catches: the wrapper redrawing or re-keying the resets."""
    scene, params = paper
    mem = with_memory(scene, MEM.MemoryConfig(kind="last_seen"))
    a = ev.make_starts(scene, params, 64, 3)
    b = ev.make_starts(mem, params, 64, 3)
    np.testing.assert_array_equal(np.asarray(a.world.robot_xy), np.asarray(b.world.inner.robot_xy))
    np.testing.assert_array_equal(np.asarray(a.obs.x), np.asarray(b.obs.x[:, :5]))


def test_last_seen_holds_x_at_the_loss_and_ages(paper):
    """An object turned out of view keeps its last observed features and counts the ticks since.
    Catches: x zeroed out of view; the held x taken a tick late or early; the age not reset."""
    scene, params = paper
    mem = with_memory(scene, MEM.MemoryConfig(kind="last_seen"))
    states = walk(mem, params, start(mem, params), [SPIN_LEFT] * 20 + [SPIN_RIGHT] * 40)
    seen = np.array([np.asarray(s.world.camera.visible) for s in states])
    cam_x = np.array([np.asarray(s.world.camera.x) for s in states])
    x = np.array([np.asarray(s.obs.x) for s in states])
    assert x.shape[1] == 7 and mem.obs_dim == 7
    ball_lost = np.flatnonzero(~seen[:, 0])
    assert ball_lost.size > 3, "the spin should lose the ball"
    t = ball_lost[0]
    last = np.flatnonzero(seen[:t, 0])[-1]
    run_end = t + np.flatnonzero(seen[t:, 0])[0] if seen[t:, 0].any() else len(states)
    for u in range(t, run_end):
        np.testing.assert_array_equal(x[u, :2], cam_x[last, :2])  # held at the loss
        assert x[u, 5] == u - last  # ticks since seen
        assert not np.asarray(states[u].obs.visible)[0]  # still lost: Obs.visible is the camera's
    assert seen[run_end:, 0].any(), "the spin back should see the ball again"
    np.testing.assert_array_equal(x[run_end, :2], cam_x[run_end, :2])
    assert x[run_end, 5] == 0


def test_efference_sums_commands_and_resets_on_sighting(paper):
    """The wheel commands sent since each object was lost, summed in motor units, back to 0 when
    it is seen again. Catches: commands summed while in view; no reset; wheels swapped."""
    scene, params = paper
    mem = with_memory(scene, MEM.MemoryConfig(kind="efference"))
    prims = [SPIN_LEFT] * 20 + [FORWARD] * 3 + [SPIN_RIGHT] * 40
    states = walk(mem, params, start(mem, params), prims)
    table = np.asarray(scene.wheel_table, np.float32)
    seen = np.array([np.asarray(s.world.camera.visible) for s in states])
    x = np.array([np.asarray(s.obs.x) for s in states])
    assert x.shape[1] == 5 + 2 + 4
    for obj in (0, 1):
        total = np.zeros(2, np.float32)
        for u in range(1, len(states)):
            total = np.zeros(2, np.float32) if seen[u, obj] else total + table[prims[u - 1]]
            np.testing.assert_allclose(x[u, 7 + 2 * obj : 9 + 2 * obj], total)
    first_loss = np.flatnonzero(~seen[:, 0])[0]
    assert seen[first_loss:, 0].any(), "the ball is lost, then seen again"
    assert table[SPIN_LEFT][0] < table[SPIN_LEFT][1], "spin left: left wheel back, right forward"


def test_odometry_fit_recovers_a_known_motion():
    """Transitions made by a known per-primitive linear motion give that motion back.
    Catches: the fit ignoring the primitive, the object masks, or the bias column."""
    rng = np.random.default_rng(0)
    n, m, p = 4000, 5, 3
    objects = np.array([0, 0, 1, 1, 1])
    scale = np.array([270, 540, 480, 512, 2], np.float32)
    true = np.zeros((p, m + 1, m), np.float32)
    for a in range(p):
        for o in (0, 1):
            cols = np.flatnonzero(objects == o)
            true[a][np.ix_(cols, cols)] = rng.normal(0, 0.05, (cols.size, cols.size))
            true[a][m, cols] = rng.normal(0, 0.2, cols.size)
    x0 = rng.uniform(-1, 1, (n, m)).astype(np.float32) * scale
    prim = rng.integers(0, p, n)
    z0 = x0 / scale
    dz = np.einsum("ni,nij->nj", np.concatenate([z0, np.ones((n, 1))], 1), true[prim])
    x1 = ((z0 + dz) * scale).astype(np.float32)
    vis = np.ones((n, 2), bool)
    w, used = MEM.fit_odometry_model(
        x0, x1, vis, vis, prim, np.ones(n, bool), objects, scale, p, 1e-6
    )
    np.testing.assert_allclose(np.asarray(w), true, atol=2e-4)
    assert int(np.sum(used)) == 2 * n


def test_odometry_from_the_paper_scene_turns_the_right_way(paper):
    """The model fitted from random-primitive experience moves the image the way each spin turns
    the camera (spin left: features move right), and counts its experience. Catches: the
    primitive index shifted against the change it explains; experience not counted."""
    scene, params = paper
    cfg = MEM.MemoryConfig(kind="odometry", fit_envs=128, fit_ticks=48)
    model = fit_odometry(scene, params, cfg, jax.random.PRNGKey(1))
    assert model.ticks == 128 * 48
    x = jnp.array([30.0, 0.0, 100.0, 0.0, 0.0])
    left = np.asarray(model.predict(x, SPIN_LEFT))
    right = np.asarray(model.predict(x, SPIN_RIGHT))
    assert left[1] > 40 and left[3] > 40 and right[1] < -40 and right[3] < -40


def test_odometry_carries_past_the_image_edge(paper):
    """A ball turned out of view is carried on beyond the edge by the model (x2 past -256 px on a
    spin right), not held. Catches: the odometry kind falling back to last_seen."""
    scene, params = paper
    mem = MemoryScene(scene, MEM.MemoryConfig(kind="odometry"), symmetric_model(scene))
    states = walk(mem, params, start(mem, params), [SPIN_RIGHT] * 12)
    seen = np.array([np.asarray(s.world.camera.visible)[0] for s in states])
    x2 = np.array([float(s.obs.x[1]) for s in states])
    lost = np.flatnonzero(~seen)
    assert lost.size >= 2
    assert x2[lost[-1]] < -256 - 60 and np.all(np.diff(x2[lost]) == pytest.approx(-60.0, abs=1e-3))


@pytest.mark.parametrize("kind", ["last_seen", "efference", "odometry"])
def test_a_mirrored_world_gives_mirrored_memory(paper, kind):
    """The world mirrored across the field's centre line, with mirrored primitives, gives the
    mirrored memory (x2, x4, x5 and the wheel order flip). Catches: a side-dependent memory (a
    sign lost, the wheels not swapped, a left-only carry)."""
    scene, params = paper
    cfg = MEM.MemoryConfig(kind=kind)
    model = symmetric_model(scene) if kind == "odometry" else None
    mem = MemoryScene(scene, cfg, model)
    prims = [SPIN_LEFT] * 14 + [2] * 5 + [SPIN_RIGHT] * 25 + [5] * 4
    a = walk(mem, params, start(mem, params, (0.2, -0.3), 1.3, (0.5, 0.4)), prims)
    b = walk(
        mem,
        params,
        start(mem, params, (-0.2, -0.3), np.pi - 1.3, (-0.5, 0.4)),
        MIRROR_PRIMITIVE[prims],
    )
    flip = np.concatenate([MIRROR_X, np.ones(mem.obs_dim - 5, np.float32)])
    if kind == "efference":
        flip = flip.copy()
        order = np.r_[np.arange(7), 8, 7, 10, 9]
    else:
        order = np.arange(mem.obs_dim)
    assert not all(np.asarray(s.world.camera.visible).all() for s in a), "memory must be used"
    for sa, sb in zip(a, b):
        np.testing.assert_allclose(
            np.asarray(sb.obs.x), (np.asarray(sa.obs.x) * flip)[order], rtol=1e-4, atol=2e-2
        )
        np.testing.assert_array_equal(np.asarray(sa.obs.visible), np.asarray(sb.obs.visible))


def test_memory_never_sees_the_true_state(paper):
    """Two worlds that look the same to the camera at every tick (the ball moved away along its
    bearing while out of view) give the same last_seen and odometry memory. Catches: memory
    reading world poses (a lost ball's size taken from where it really is)."""
    scene, params = paper
    for kind, model in (("last_seen", None), ("odometry", symmetric_model(scene))):
        mem = MemoryScene(scene, MEM.MemoryConfig(kind=kind), model)
        s = start(mem, params, (0.0, 0.0), np.pi / 2, (-0.2, 1.2))  # ball in view, left of centre
        assert bool(s.world.memory.known[0]) and bool(s.world.camera.visible[0])
        lost = walk(mem, params, s, [SPIN_RIGHT] * 8)[-1]
        assert not bool(lost.world.camera.visible[0]) and bool(lost.world.memory.known[0])
        inner = lost.world.inner
        farther = inner.robot_xy + 1.5 * (inner.ball_xy - inner.robot_xy)
        moved = lost.replace(world=lost.world.replace(inner=inner.replace(ball_xy=farther)))
        step = jax.jit(lambda s_, a: mem.step(s_, a, params))
        na, nb = step(lost, jnp.int32(SPIN_RIGHT)), step(moved, jnp.int32(SPIN_RIGHT))
        assert not bool(na.world.camera.visible[0]) and not bool(nb.world.camera.visible[0])
        np.testing.assert_array_equal(np.asarray(na.obs.x), np.asarray(nb.obs.x))


def test_bad_memory_kind_is_one_clear_error():
    """Catches: an unknown kind silently running as lost_side."""
    with pytest.raises(ParamError, match="memory kind 'nosuch' is unknown; the kinds: lost_side"):
        MEM.MemoryConfig(kind="nosuch").validate()
    with pytest.raises(ParamError, match="needs a fitted model"):
        MemoryScene(make_scene("paper"), MEM.MemoryConfig(kind="odometry"), None)
