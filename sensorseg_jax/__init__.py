"""sensorseg_jax: sensor space segmentation for mobile robot learning, in JAX.

Layers, bottom to top: params -> sensing -> scenes -> rollouts -> learning ->
methods -> experiments. A lower layer never imports a higher one.

The public face (README, "Use it from Python") is this module: a few names that call
straight into the layers, each imported on first use, so `import sensorseg_jax` loads
no method, learner or plotting code:

    make_scene          scenes.make_scene                 a Scene (engine) by name
    make_starts         learning.evaluation.make_starts   Table 1's evaluation starts
    Method1Config       methods.method1.Method1Config     method 1's budget and readings
    build_method1       methods.method1.build             method 1, stage by stage
    make_build_method1  methods.method1.make_build        the same, one jittable function
    build_method1_batch methods.method1.build_batch       the same for a stacked batch of points
    method1_summary     methods.method1.summary           states, stages, coverage, ticks
    run_trials          learning.evaluation.run_trials    final states of every trial
    evaluate            learning.evaluation.evaluate      success rate, CI, failures
    plot_states         plotting.states                   Fig. 6: slices of the ellipsoids
    GOAL, EVENT_NAMES   scenes.base                       trial end codes

The face adds no logic: each function is the layer function it names.
"""

__version__ = "0.1.0"

# XLA CPU flag defaults (only when XLA_FLAGS is unset): before anything starts XLA.
from sensorseg_jax import _xla  # noqa: E402

_xla.apply_default_flags()

# Before anything imports mujoco: MUJOCO_GL=osmesa without libOSMesa must not break `import mujoco`.
from sensorseg_jax import _gl_env  # noqa: E402

_gl_env.guard()

# Small Cholesky / triangular / LU factorisations as XLA ops on CPU: jaxlib 0.10's batched
# LAPACK kernels can deadlock the CPU thread pool (see sensorseg_jax/linalg.py).
from sensorseg_jax import linalg as _linalg  # noqa: E402

_linalg.install()

# brax.envs.get_environment("sensorseg_soccer") after `import sensorseg_jax`, without
# importing brax here (the env registers itself when brax.envs is imported).
from sensorseg_jax.envs import install_brax_registration as _install_brax_registration  # noqa: E402

_install_brax_registration()


# ---- the public face -----------------------------------------------------------------------


def make_scene(name: str = "paper", **options):
    """A scene (simulation engine) by name: "paper" (Simulation II, pure-JAX kinematics),
    "gridworld" (Simulation I), "mjx" (MuJoCo MJX physics), "mujoco_c" (C MuJoCo).

    The scene is stateless; `scene.default_params()` gives its params pytree (`SoccerParams`
    for "paper": lengths in m, times in s, speeds in m/s, one tick = 33 ms). Its
    `reset(key, params)` / `step(state, primitive, params)` act on one env; `vmap` them.
    Sensor vectors are f32[5] (x1..x5: ball diameter and position, goal size, position and
    orientation, in pixels of a 512 x 480 image, x5 a ratio); primitives are i32 indices
    into `scene.primitive_names` (8 wheel-command pairs).
    """
    from sensorseg_jax.scenes import make_scene as _make_scene

    return _make_scene(name, **options)


def make_starts(scene, params, num_trials: int = 5000, seed: int = 0):
    """The evaluation starts: `num_trials` random trial starts with ball and goal in view,
    drawn from `seed` (a batched `SceneState`, leading axis [num_trials]). With the
    defaults, on the paper scene, these are exactly Table 1's 5000 starts of seed 0."""
    from sensorseg_jax.learning.evaluation import make_starts as _make_starts

    return _make_starts(scene, params, num_trials, seed)


def build_method1(scene, params, config=None, key=None, progress: bool = False):
    """Build method 1's state space (concentration ellipsoids, stage by stage outward from
    the goal) and the policy it implies.

    config: `Method1Config` (default: Table 1's, 65536 random-primitive rollouts of up to
    100 ticks per stage); key: a `jax.random` key (default `PRNGKey(0)`). Returns a
    `Method1Result`: `.policy` (a `Method1Policy` over K = max_stages x 8 ellipsoid slots,
    `.policy.ells.mean` f32[K, 5], `.cov` f32[K, 5, 5], `.active` bool[K]) and `.build`
    (per-stage coverage f32[max_stages], ticks simulated i32[max_stages]).
    """
    import jax

    from sensorseg_jax.methods import method1

    config = method1.Method1Config() if config is None else config
    key = jax.random.PRNGKey(0) if key is None else key
    return method1.build(scene, params, config, key, progress)


def make_build_method1(scene, params, config):
    """The same construction as `build_method1` as one pure function `build(key) ->
    Method1Result` (all `config.max_stages` stages scanned): jit it, or `vmap` it over keys
    (seeds) and over `config`'s array fields (e.g. `coverage_threshold`, a float in (0, 1])."""
    from sensorseg_jax.methods import method1

    return method1.make_build(scene, params, config)


def build_method1_batch(scene, params, config, keys):
    """`build_method1` for a batch of points stacked on a leading axis (`params` prepared with
    `scene.prepare` then stacked, `config`'s array fields, `keys`): `build`'s loop of stages,
    each stage one vmapped call over the batch. Far faster than `vmap` of `make_build_method1`
    (which scans every stage over every slot); the sweeps run on it."""
    from sensorseg_jax.methods import method1

    return method1.build_batch(scene, params, config, keys)


def method1_summary(scene, config, built) -> dict:
    """Plain-Python facts of a built method 1: `num_states` (slots in use), `states_per_stage`,
    `coverage` (share of observed start vectors inside a state), `search_ticks` (33 ms ticks
    simulated while building, summed over envs), and `states` (per state: stage, action,
    mean [5] and covariance [5][5] in pixels)."""
    from sensorseg_jax.methods import method1

    return method1.summary(scene, config, built)


def run_trials(scene, params, starts, policy, seed: int = 0):
    """Run `policy` from every start until each trial ends (goal, ball out, robot out, or the
    500-tick time limit); jitted. Returns the final states, batched [num_trials]:
    `.event` i32 (compare with `GOAL`), `.t` i32 ticks of 33 ms. Traceable inside `vmap`."""
    from sensorseg_jax.learning.evaluation import run_trials as _run_trials

    return _run_trials(scene, params, starts, policy, seed)


def evaluate(scene, params, starts, policy, seed: int = 0) -> dict:
    """`run_trials`, summarised: `success_rate` (a share in [0, 1]), `success_ci95` (95 %
    Wilson interval), `trials`, `successes`, `mean_ticks_to_goal` (33 ms ticks), `failures`
    (counts of ball_out, robot_out, timeout) and `taxonomy` (time-outs as loop / stuck / other)."""
    from sensorseg_jax.learning.evaluation import evaluate as _evaluate

    return _evaluate(scene, params, starts, policy, seed)


def plot_states(scene, summary: dict, path) -> None:
    """Fig. 6: 3-D slices (x1, x2, x3 at x4 = x5 = 0, in pixels) of method 1's ellipsoids,
    one panel per stage, from `method1_summary(...)`; writes a PNG to `path`."""
    from sensorseg_jax.plotting.states import ellipsoid_slices_figure

    ellipsoid_slices_figure(summary["states"], scene.feature_names, path)


_LAZY = {
    "Method1Config": ("sensorseg_jax.methods.method1", "Method1Config"),
    "GOAL": ("sensorseg_jax.scenes.base", "GOAL"),
    "EVENT_NAMES": ("sensorseg_jax.scenes.base", "EVENT_NAMES"),
}

__all__ = [
    "make_scene",
    "make_starts",
    "Method1Config",
    "build_method1",
    "make_build_method1",
    "build_method1_batch",
    "method1_summary",
    "run_trials",
    "evaluate",
    "plot_states",
    "GOAL",
    "EVENT_NAMES",
]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'sensorseg_jax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
