"""The action search's candidate call in three layouts, on one method 1 row's states.

    python -m benchmarks.action_search [--method proposed] [--states 6] [--repeats 2] [--smoke]

`methods.action_search` scores every primitive of one state on the same starts. Layouts, each
timed on the same states in interleaved rounds (`benchmarks.timing.time_interleaved`):
  vmapped      a `vmap` over the candidates around the trial runner (the layout before
               issue 25's speed work: the baseline)
  flat         the candidates as one flat batch, a policy per trial
  flat_shrink  that, with the trials still running gathered into half, a quarter and an
               eighth of the batch as the others end (the package's layout)
Every layout must give the same goals and ticks for every state (`same_scores`); the JSON
holds CPU seconds per call, the ratio of each to the baseline, and the ticks the trials used
against the ticks a batch that waits for its longest trial steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.timing import time_interleaved
from sensorseg_jax.cli import ArgumentParser, add_debug_flag, out_dir, positive_int, run_cli
from sensorseg_jax.results import run_metadata, write_json_atomic

METHODS = ("proposed", "fixed_length")


def vmapped_candidates_fn(scene, params, set_action, num_primitives):
    """The baseline: a vmap over the candidates of the unbatched trial runner."""
    from sensorseg_jax.learning import evaluation as ev
    from sensorseg_jax.scenes.base import GOAL, jit_over_params

    run = ev._run_trials_fn(scene, False)

    def score(p, starts, policy, state):
        def one(a):
            final = run(p, starts, set_action(policy, state, a), jax.random.PRNGKey(0))
            return jnp.sum(final.event == GOAL), jnp.sum(final.t)

        return jax.vmap(one)(jnp.arange(num_primitives))

    return jit_over_params(scene, params, score, "action_scores_vmapped")


def main(argv=None):
    parser = ArgumentParser(
        prog="python -m benchmarks.action_search", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--method", choices=METHODS, default="proposed", help="whose states")
    parser.add_argument("--states", type=positive_int, default=6, help="states timed per round")
    parser.add_argument("--repeats", type=positive_int, default=2, help="interleaved rounds")
    parser.add_argument(
        "--out", type=out_dir, default="results/throughput", help="folder for action_search.json"
    )
    parser.add_argument("--smoke", action="store_true", help="Table 1's smoke budget (for tests)")
    add_debug_flag(parser)
    args = parser.parse_args(argv)

    from experiments import table1 as T1
    from sensorseg_jax.methods import action_search as AS
    from sensorseg_jax.methods import method1 as M
    from sensorseg_jax.scenes import make_scene

    cfg = T1.Table1Config.smoke() if args.smoke else T1.Table1Config()
    scene = make_scene(cfg.scene)
    params = cfg.world.apply(scene.default_params()).validate()
    key = jax.random.fold_in(jax.random.PRNGKey(0), T1.METHODS.index(args.method))
    policy = M.build(scene, params, getattr(cfg, args.method), key, False).policy.compact()
    starts = scene.reset_batch(jax.random.fold_in(key, 0xAC7), params, cfg.proposed_plus.trials)
    states = [jnp.int32(s) for s in policy.decision_states()[: args.states]]
    set_action = lambda p, s, a: p.with_action(s, a)  # noqa: E731
    A = scene.num_primitives
    layouts = {
        "vmapped": vmapped_candidates_fn(scene, params, set_action, A),
        "flat": AS._candidates_fn(scene, params, set_action, A, shrink=False),
        "flat_shrink": AS._candidates_fn(scene, params, set_action, A),
    }
    scores = {
        name: [tuple(np.asarray(x).tolist() for x in fn(starts, policy, s)) for s in states]
        for name, fn in layouts.items()
    }  # the first calls compile; their scores are compared
    times = time_interleaved(
        {
            name: lambda fn=fn: [jax.block_until_ready(fn(starts, policy, s)) for s in states]
            for name, fn in layouts.items()
        },
        args.repeats,
    )
    used = sum(sum(t) for _, t in scores["vmapped"])
    trial_ticks = int(params.trial_ticks)
    per_call = {name: t[2] / len(states) for name, t in times.items()}
    payload = {
        "benchmark": "action_search",
        "method": args.method,
        "smoke": args.smoke,
        "num_states_timed": len(states),
        "trials_per_candidate": int(starts.t.shape[0]),
        "candidates": A,
        "cpu_seconds_per_call": per_call,
        "wall_seconds_per_call_best": {n: t[0] / len(states) for n, t in times.items()},
        "speedup_cpu_vs_vmapped": {n: per_call["vmapped"] / v for n, v in per_call.items()},
        "same_scores": all(v == scores["vmapped"] for v in scores.values()),
        "ticks_used": int(used),
        "ticks_if_every_trial_ran_the_limit": len(states)
        * A
        * int(starts.t.shape[0])
        * trial_ticks,
        **run_metadata(),
    }
    path = write_json_atomic(args.out / "action_search.json", payload)
    for name in layouts:
        print(
            f"{name:12s} {per_call[name]:7.3f} CPU s per call  "
            f"{payload['speedup_cpu_vs_vmapped'][name]:5.2f}x the vmapped layout"
        )
    print(f"same goals and ticks in every layout: {payload['same_scores']}\nwrote {path}")


if __name__ == "__main__":
    run_cli(main)
