"""Throughput of the MJX soccer scene on this machine, next to C MuJoCo on the same MJCF.

    python -m benchmarks.mjx_throughput [--out results/mjx_throughput] [--smoke]

For each batch size B (256, 1024, 4096), from the same random observed starts and the
same random primitive per env and tick (drawn before timing):

- `mjx_physics`: a jitted `lax.scan` over ticks of the vmapped physics tick alone (the
  wheel command, then `physics.substeps` calls of `mjx.step`): physics steps per second.
- `mjx_env`: the same scan over `scene.step_batch`, the whole scene tick (physics,
  events, the camera model with its one-tick delay, lost-side memory, frozen terminal
  states): env-ticks per second (and the physics steps they contain).
- `mujoco_c`: `mujoco.rollout.rollout` of the MJCF built from the same params
  (`mjcf.build_model`), the same start states and wheel controls, `threads` MjData
  (one per thread: the threads XLA's CPU client uses here, so both get the same cores).

- `mujoco_c_in_jax`: the `mujoco_c` scene (the same MJCF on C MuJoCo behind the scene
  interface, `jax.pure_callback` into `mujoco.rollout` once per tick for the batch, the
  same `threads`) in the same jitted scans as MJX: `physics` (the vmapped physics tick)
  and `env` (`scene.step_batch`), from the same starts and primitives.

`ratio_vs_mujoco_c` = MJX physics steps/s over C MuJoCo physics steps/s, per B (below 1:
C is faster on this CPU); `ratio_vs_mujoco_c_cpu` the same per CPU second of each (all
threads), steadier when other jobs share the machine. `mujoco_c_in_jax_vs_bare` = the in-JAX C physics steps/s over
bare `mujoco.rollout`'s (the cost of the JAX boundary, one crossing per tick instead of
one rollout call for all ticks; `_cpu`: per CPU second, steadier on a shared machine). Compile time is measured apart and excluded; rates are of the
best of `repeats` timed calls (medians and CPU-time rates alongside: the machine may be
shared). Terminal envs stay in the batch, as in every batched rollout.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout

from benchmarks.timing import time_calls as _time
from experiments.common import finish
from sensorseg_jax.cli import (
    ArgumentParser,
    add_debug_flag,
    nonneg_int,
    out_dir,
    positive_int,
    run_cli,
)
from sensorseg_jax.scenes import RUNNING, make_scene
from sensorseg_jax.scenes.mjcf import build_model, wheel_targets

BATCHES = (256, 1024, 4096)


def _rates(work, best, median, cpu):
    return dict(
        per_s=work / best, per_s_median=work / median, per_cpu_s=work / cpu, seconds_per_call=best
    )


def bench_jitted(fn, args, work, repeats):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(*args))  # warm-up
    best, median, cpu = _time(lambda: jax.block_until_ready(compiled(*args)), repeats)
    return dict(**_rates(work, best, median, cpu), compile_s=compile_s), out


def c_states(model, qpos, qvel, act):
    """Full physics states of C MuJoCo from the MJX starts (one row per env)."""
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(model)
    out = np.zeros((qpos.shape[0], mujoco.mj_stateSize(model, spec)))
    for i in range(qpos.shape[0]):
        data.qpos[:], data.qvel[:], data.act[:] = qpos[i], qvel[i], act[i]
        mujoco.mj_getState(model, data, out[i], spec)
    return out


def bench_c(model, init, control, threads, repeats):
    datas = [mujoco.MjData(model) for _ in range(threads)]
    rollout.rollout(model, datas, init[:1], control[:1])  # warm-up (thread pool, caches)
    best, median, cpu = _time(lambda: rollout.rollout(model, datas, init, control), repeats)
    return _rates(init.shape[0] * control.shape[1], best, median, cpu)


def xla_threads() -> int:
    """Cores this process may run on: the size of XLA's CPU thread pool."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def main(argv=None):
    parser = ArgumentParser(
        prog="python -m benchmarks.mjx_throughput",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--out", type=out_dir, default=Path("results") / "mjx_throughput")
    parser.add_argument("--seed", type=nonneg_int, default=0)
    parser.add_argument(
        "--smoke", action="store_true", help="tiny batches and few ticks (for tests)"
    )
    parser.add_argument("--ticks", type=positive_int, default=10, help="ticks per timed call")
    parser.add_argument("--repeats", type=positive_int, default=3)
    parser.add_argument(
        "--threads", type=positive_int, default=None, help="C MuJoCo threads (default: XLA's)"
    )
    add_debug_flag(parser)
    args = parser.parse_args(argv)
    batches = (8, 16) if args.smoke else BATCHES
    ticks, repeats = (2, 1) if args.smoke else (args.ticks, args.repeats)
    threads = args.threads or xla_threads()

    started = time.perf_counter()
    scene = make_scene("mjx")
    params = scene.default_params().validate()
    substeps = params.physics.substeps
    c_model = build_model(params)
    c_scene = make_scene("mujoco_c", threads=threads)
    key = jax.random.PRNGKey(args.seed)
    per_b = {}
    for num_envs in batches:
        k_reset, k_prim = jax.random.split(jax.random.fold_in(key, num_envs))
        starts = jax.block_until_ready(
            jax.jit(lambda k: scene.reset_batch(k, params, num_envs))(k_reset)
        )
        prims = jax.random.randint(k_prim, (ticks, num_envs), 0, scene.num_primitives, jnp.int32)
        commands = scene.wheel_table[prims] * params.max_speed  # [ticks, B, 2] in m/s

        def physics(data, commands):
            tick = jax.vmap(lambda d, c: scene.physics_tick(d, c, params))
            return jax.lax.scan(lambda d, c: (tick(d, c), None), data, commands)[0]

        def env(states, prims):
            return jax.lax.scan(lambda s, a: (scene.step_batch(s, a, params), None), states, prims)[
                0
            ]

        steps = num_envs * ticks * substeps
        mjx_physics, _ = bench_jitted(physics, (starts.world.data, commands), steps, repeats)
        mjx_env, final = bench_jitted(env, (starts, prims), num_envs * ticks, repeats)
        mjx_env["physics_steps_per_s"] = mjx_env["per_s"] * substeps

        data = starts.world.data
        init = c_states(
            c_model, *(np.asarray(a, np.float64) for a in (data.qpos, data.qvel, data.act))
        )
        left, right = wheel_targets(np.asarray(commands, np.float64), params)
        control = np.repeat(np.stack([left, right], -1).transpose(1, 0, 2), substeps, axis=1)
        c = bench_c(c_model, init, np.ascontiguousarray(control), threads, repeats)

        c_starts = jax.jit(lambda k: c_scene.reset_batch(k, params, num_envs))(k_reset)

        def c_physics(data, commands):
            tick = jax.vmap(lambda d, c: c_scene.physics_tick(d, c, params))
            return jax.lax.scan(lambda d, c: (tick(d, c), None), data, commands)[0]

        def c_env(states, prims):
            return jax.lax.scan(
                lambda s, a: (c_scene.step_batch(s, a, params), None), states, prims
            )[0]

        c_jax_physics, _ = bench_jitted(c_physics, (c_starts.world.data, commands), steps, repeats)
        c_jax_env, _ = bench_jitted(c_env, (c_starts, prims), num_envs * ticks, repeats)
        c_jax_env["physics_steps_per_s"] = c_jax_env["per_s"] * substeps
        c_in_jax = dict(
            physics=c_jax_physics,
            env=c_jax_env,
            vs_bare=c_jax_physics["per_s"] / c["per_s"],
            vs_bare_cpu=c_jax_physics["per_cpu_s"] / c["per_cpu_s"],
        )

        per_b[str(num_envs)] = dict(
            num_envs=num_envs,
            ticks_per_call=ticks,
            physics_steps_per_call=steps,
            mjx_physics=mjx_physics,
            mjx_env=mjx_env,
            mujoco_c=c,
            ratio_vs_mujoco_c=mjx_physics["per_s"] / c["per_s"],
            mujoco_c_in_jax=c_in_jax,
            ratio_vs_mujoco_c_cpu=mjx_physics["per_cpu_s"] / c["per_cpu_s"],
            running_fraction_end=float(jnp.mean(final.event == RUNNING)),
        )
        print(
            f"B={num_envs:5d}  MJX {mjx_physics['per_s'] / 1e3:7.1f} k steps/s "
            f"(compile {mjx_physics['compile_s']:.0f} s), env {mjx_env['per_s'] / 1e3:6.2f} k ticks/s"
            f"  | C rollout ({threads} threads) {c['per_s'] / 1e3:7.1f} k steps/s"
            f"  | MJX / C {per_b[str(num_envs)]['ratio_vs_mujoco_c']:.3f}",
            flush=True,
        )
        print(
            f"         mujoco_c in JAX {c_jax_physics['per_s'] / 1e3:7.1f} k steps/s "
            f"(x{c_in_jax['vs_bare']:.2f} of bare rollout, x{c_in_jax['vs_bare_cpu']:.2f} per CPU s), env {c_jax_env['per_s'] / 1e3:6.2f} k ticks/s",
            flush=True,
        )

    physics = params.physics
    payload = dict(
        benchmark="mjx_throughput",
        scene="mjx",
        smoke=args.smoke,
        seed=args.seed,
        batches=list(batches),
        threads=threads,
        substeps=substeps,
        timestep=float(params.tick) / substeps,
        solver=dict(
            solver="Newton",
            iterations=physics.solver_iterations,
            ls_iterations=physics.ls_iterations,
            cone=physics.cone,
            integrator="implicitfast",
        ),
        contacts=[
            "wheel_l-floor",
            "wheel_r-floor",
            "ball-floor",
            "ball-chassis",
            "ball-post_l",
            "ball-post_r",
        ],
        per_B=per_b,
        mjx_physics_steps_per_s={b: e["mjx_physics"]["per_s"] for b, e in per_b.items()},
        mjx_env_ticks_per_s={b: e["mjx_env"]["per_s"] for b, e in per_b.items()},
        mujoco_c_physics_steps_per_s={b: e["mujoco_c"]["per_s"] for b, e in per_b.items()},
        ratio_vs_mujoco_c={b: e["ratio_vs_mujoco_c"] for b, e in per_b.items()},
        ratio_vs_mujoco_c_cpu={b: e["ratio_vs_mujoco_c_cpu"] for b, e in per_b.items()},
        mujoco_c_in_jax_physics_steps_per_s={
            b: e["mujoco_c_in_jax"]["physics"]["per_s"] for b, e in per_b.items()
        },
        mujoco_c_in_jax_env_ticks_per_s={
            b: e["mujoco_c_in_jax"]["env"]["per_s"] for b, e in per_b.items()
        },
        mujoco_c_in_jax_vs_bare={b: e["mujoco_c_in_jax"]["vs_bare"] for b, e in per_b.items()},
        mujoco_c_in_jax_vs_bare_cpu={
            b: e["mujoco_c_in_jax"]["vs_bare_cpu"] for b, e in per_b.items()
        },
        total_wall_seconds=time.perf_counter() - started,
    )
    path = finish(args.out, payload, started)
    print(f"wrote {path}")
    return payload


if __name__ == "__main__":
    run_cli(main)
