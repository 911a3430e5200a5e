"""The world's params as traced leaves (issue 25): one compilation serves every value, and a
traced (prepared) params point gives the bits its Python-float params give."""

import hashlib

import jax
import numpy as np
import pytest

import sensorseg_jax as ssj
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.learning.policy import EpsilonPolicy, RepeatPrimitive
from sensorseg_jax.params import ParamError, prepare_soccer
from sensorseg_jax.scenes.memory import memory_key, with_memory
from sensorseg_jax.sensing.memory import MemoryConfig
from sensorseg_jax.sweeps.batching import stack
from sensorseg_jax.timing import PhaseTimer

SCENE = ssj.make_scene("paper")
BASE = SCENE.default_params()
# Two world points that differ in traced leaves only: the camera angle, the ball's friction,
# the motor lag, the robot's speed and the time limit.
OTHER = BASE.replace(
    camera=BASE.camera.replace(fov_deg=65.0),
    ball_decay_period=1.0,
    motor_lag=0.15,
    max_speed=0.9,
    trial_ticks=300,
)


def digest(tree) -> str:
    return hashlib.sha256(
        b"".join(np.asarray(x).tobytes() for x in jax.tree.leaves(tree))
    ).hexdigest()


def _roll(scene, params, starts, prims):
    def tick(s, a):
        return jax.vmap(lambda st, aa: scene.step(st, aa, params))(s, a), None

    return jax.lax.scan(tick, starts, prims)[0]


def _random_walk(scene, params, n=600, ticks=40):
    starts = ev.make_starts(scene, params, n, seed=3)
    prims = jax.random.randint(jax.random.PRNGKey(1), (ticks, n), 0, scene.num_primitives)
    return starts, prims


# Walls (a static switch) are left out: under a multi-tick scan their bounce agreed up to one
# ball in ~18000 env-ticks by an ulp (tick by tick, exactly), an XLA loop optimisation.
@pytest.mark.parametrize("params", [BASE, OTHER], ids=["defaults", "other_world"])
def test_traced_params_give_the_closed_over_bits(params):
    """The step under prepared params passed traced equals the step with the same params closed
    over as Python floats, bit for bit, over 40 ticks of random primitives (what keeps Table 1's
    rows equal). Catches: a product of constants that XLA folds (`0.5 * omega * dt`) computed in
    another order (mutation run: caught). Constants derived in float32 at run time instead of
    folded on the host give the same floats at these two points (mutation run: not caught); the
    Table 1 comparison is the check for those."""
    starts, prims = _random_walk(SCENE, params)
    closed = jax.jit(lambda s, a: _roll(SCENE, params, s, a))(starts, prims)
    traced = jax.jit(lambda p, s, a: _roll(SCENE, p, s, a))(SCENE.prepare(params), starts, prims)
    assert digest(closed) == digest(traced)
    assert np.any(np.asarray(closed.world.ball_vel) != 0)  # the walk pushes balls (collide ran)


def test_a_vmap_over_two_world_points_gives_each_unbatched_run():
    """`vmap` over two prepared world points (stacked) gives, per member, what each point's own
    unbatched run gives. Catches: one point's folded constants served to another (the prepare
    cache keyed wrongly; mutation run: caught)."""
    points = [BASE, OTHER]
    runs = [_random_walk(SCENE, p) for p in points]
    one = [jax.jit(lambda s, a, p=p: _roll(SCENE, p, s, a))(*run) for p, run in zip(points, runs)]
    batched = jax.jit(jax.vmap(lambda p, s, a: _roll(SCENE, p, s, a)))(
        stack([SCENE.prepare(p) for p in points]),
        stack([r[0] for r in runs]),
        stack([r[1] for r in runs]),
    )
    for i, single in enumerate(one):
        member = jax.tree.map(lambda a, i=i: a[i], batched)
        assert digest(member) == digest(single)
    assert digest(one[0]) != digest(one[1])


def test_evaluation_compiles_once_for_every_world_value():
    """A second world point with other values of the traced leaves reuses the evaluation's
    compiled programs: no compile, counted by the compile counter. Catches: `_jitted` keying
    on the params' values (one compile per world point, the old closure)."""
    policy = EpsilonPolicy(RepeatPrimitive(0), epsilon=0.5, num_primitives=SCENE.num_primitives)
    ev.evaluate(SCENE, BASE, ev.make_starts(SCENE, BASE, 64, 0), policy)
    third = OTHER.replace(camera=OTHER.camera.replace(fov_deg=50.0), tick=0.03)
    prepare_soccer(third)  # the host-side fold of its constants is its own tiny program
    with PhaseTimer() as timer:
        result = ev.evaluate(SCENE, third, ev.make_starts(SCENE, third, 64, 0), policy)
    assert timer.summary()["compiles"] == 0
    assert result["trials"] == 64


@pytest.mark.parametrize(
    "kind", [pytest.param("odometry", marks=pytest.mark.slow), "dead_reckoned"]
)
def test_memory_scenes_take_prepared_params(kind):
    """A memory scene steps under prepared params passed traced with the bits of the closed-
    over params (the memory kinds go through the same path; last_seen and efference add no
    params of their own). Catches: a memory reading a constant the host did not fold
    (dead_reckoned's widened camera, derived in float32 at run time)."""
    scene = with_memory(
        SCENE, MemoryConfig(kind=kind, fit_envs=64, fit_ticks=64), BASE, memory_key(0)
    )
    starts, prims = _random_walk(scene, BASE, n=200, ticks=20)
    closed = jax.jit(lambda s, a, sc=scene: _roll(sc, BASE, s, a))(starts, prims)
    traced = jax.jit(lambda p, s, a, sc=scene: _roll(sc, p, s, a))(
        scene.prepare(BASE), starts, prims
    )
    assert digest(closed) == digest(traced), kind


def test_prepare_rejects_a_batch_and_a_replace_drops_the_fold():
    """A stacked batch cannot be folded (prepare each point, then stack); `replace` clears the
    folded constants, so a changed param never runs with stale ones. Catches: a replace that
    keeps `derived`."""
    prepared = prepare_soccer(BASE)
    assert prepared.derived is not None and prepared == BASE
    assert prepared.replace(tick=0.05).derived is None
    with pytest.raises(ParamError, match="prepare each point"):
        prepare_soccer(stack([BASE, OTHER]))
