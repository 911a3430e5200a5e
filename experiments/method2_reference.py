"""Method 2's state space apart from its learning: Q-learning on frozen partitions, same tick budget.

    python -m experiments.method2_reference [--fov 65] [--trials 1110] [--seeds 0,1,2]

Per seed:
  1. `method2`: method 2 learns for --trials trials (Fig. 13's defaults); its final greedy policy.
  2. `method2_partition`: that learner's final states (nearest representative), frozen, Q-learned
     by the baseline's tabular learner (`learning/qlearning.py`: the 8 primitives, each held until
     the state changes or `max_action_ticks`, reward 1 for a goal, 16 envs), with method 2's own
     tick budget (the search ticks of step 1), and again with --long-budget ticks.
  3. `hand_grid`: Table 1's hand-designed 3^5 grid, Q-learned the same way with the same budget.
Once: `laws`, the ceiling ladder's hand-written decision law on the same features
(`learning/controllers.py`), without memory and with its dead-reckoned memory, greedy and with a
random primitive on 10 % of the ticks (method 2 learns with a random action 10 % of the time).
Every policy is scored on the same --eval-trials starts (scene starts of --seed).

Step 2 asks whether method 2's states could carry a better policy than it learned; step 3
what a state space made by hand reaches with as much experience.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import base_parser, finish, positive_int, run_cli, seed_list
from experiments.method2_common import (
    add_method2_args,
    setup,
    smoke_overrides,
    train_with_progress,
)
from sensorseg_jax.learning import controllers as C
from sensorseg_jax.learning import curves
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.learning import qlearning as QL
from sensorseg_jax.learning.policy import (
    EpsilonPolicy,
    Policy,
    fresh_hold,
    hold_until_state_changes,
)
from sensorseg_jax.methods import grid as G
from sensorseg_jax.methods import local_models as lm
from sensorseg_jax.methods import method2 as m2
from sensorseg_jax.pytree import pytree_dataclass

NAME = "method2_reference"


@pytree_dataclass
class PartitionQPolicy(Policy):
    """Greedy on Q over a frozen method 2 partition, each primitive held until the state changes."""

    states: m2.Method2Policy  # only its state map (`state_of`) is used
    q: jnp.ndarray

    def init(self, obs):
        return fresh_hold()

    def act(self, carry, obs, key):
        return hold_until_state_changes(
            carry, self.states.state_of(obs)[0], lambda s: jnp.argmax(self.q[s])
        )


def compact(data: lm.DataSet) -> lm.DataSet:
    """The valid slots only (classification then scans ~N_valid representatives, not the capacity)."""
    valid = np.asarray(data.valid)
    n = valid.shape[0]
    return jax.tree.map(
        lambda a: jnp.asarray(np.asarray(a)[valid]) if np.ndim(a) and np.shape(a)[0] == n else a,
        data,
    )


def tabular(
    scene,
    params,
    classify,
    num_states,
    make_policy,
    budget,
    seed,
    val,
    starts,
    max_action_ticks,
    num_envs: int = 16,
):
    """Q-learning of the primitives on a fixed state map; greedy success of the final table."""
    ticks_per_chunk = num_envs * 250
    budget = max(ticks_per_chunk, (budget // ticks_per_chunk) * ticks_per_chunk)
    cfg = QL.QConfig(
        num_envs=num_envs,
        chunk_ticks=250,
        pool_size=max(num_envs, 256),
        budget_ticks=budget,
        eval_every_ticks=max(ticks_per_chunk, budget // 8),
        patience=10**6,
        keep="last",
        max_action_ticks=max_action_ticks,
    )
    t0 = time.perf_counter()
    q, log = QL.train(
        scene,
        params,
        classify,
        num_states,
        make_policy,
        cfg,
        jax.random.PRNGKey(seed),
        lambda p: ev.evaluate(scene, params, val, p)["success_rate"],
        progress=False,
    )
    result = ev.evaluate(scene, params, starts, make_policy(q))
    return {
        "budget_ticks": budget,
        "num_envs": num_envs,
        "success_rate": result["success_rate"],
        "failures": result["failures"],
        "val_curve": [[c["ticks"], c["val_success_rate"]] for c in log["learning_curve"]],
        "wall_seconds": time.perf_counter() - t0,
    }


def one_seed(args, scene, params, cfg, trainer, seed: int, starts, val) -> dict:
    learner, metrics, _ = train_with_progress(
        trainer, jax.random.PRNGKey(seed), cfg.num_trials, args.chunk, f"method 2, seed {seed}"
    )
    budget = int(np.sum(metrics.ticks))
    data = compact(learner.data)  # the same states: classification only looks at valid slots
    nr = int(learner.num_regions)
    frozen = m2.Method2Policy.from_learner(learner.replace(data=data), scene, cfg)
    own = ev.evaluate(scene, params, starts, frozen)
    part = lambda q: PartitionQPolicy(states=frozen, q=q)  # noqa: E731
    classify = lambda o: frozen.state_of(o)[0]  # noqa: E731
    th = G.GridThresholds.thirds()
    bins = scene.memory_kind != "lost_side"  # memory: the designer's bins of it, as Table 1's
    common = dict(seed=seed, val=val, starts=starts)
    row = {
        "seed": seed,
        "method2_trials": cfg.num_trials,
        "method2_search_ticks": budget,
        "method2": {
            "num_states": nr,
            "num_data": int(data.s.shape[0]),
            "headline": curves.headline(metrics.success),
            "success_rate": own["success_rate"],
            "failures": own["failures"],
        },
        "method2_partition": tabular(
            scene,
            params,
            classify,
            nr,
            part,
            budget,
            max_action_ticks=cfg.max_action_ticks,
            **common,
        ),
        "method2_partition_long": tabular(
            scene,
            params,
            classify,
            nr,
            part,
            args.long_budget,
            max_action_ticks=cfg.max_action_ticks,
            num_envs=256,
            **common,
        ),
        "hand_grid": tabular(
            scene,
            params,
            lambda o: G.grid_state(th, o, bins),
            G.NUM_MEMORY_STATES if bins else G.NUM_STATES,
            lambda q: G.GridQPolicy(thresholds=th, q=q, memory_bins=bins),
            budget,
            max_action_ticks=QL.QConfig.max_action_ticks,
            **common,
        ),
    }
    row["method2_partition"]["num_states"] = row["method2_partition_long"]["num_states"] = nr
    row["hand_grid"]["num_states"] = G.NUM_OBSERVED_STATES
    row["hand_grid"]["memory_bins"] = bins
    return row


def laws(scene, params, starts) -> dict:
    """The hand-written law without and with memory, greedy and with 10 % random primitives."""
    out = {}
    for name, memory in (("memoryless", False), ("with_memory", True)):
        law = C.ObservationController.for_scene(scene, params, C.LawConfig(), memory=memory)
        out[name] = {
            "success_rate": ev.evaluate(scene, params, starts, law)["success_rate"],
            "success_rate_random_0.1": ev.evaluate(
                scene,
                params,
                starts,
                EpsilonPolicy(base=law, epsilon=0.1, num_primitives=scene.num_primitives),
            )["success_rate"],
        }
    return out


def markdown(rows, fov, law=None) -> str:
    def pct(r, name):
        return f"{100 * r[name]['success_rate']:.1f} %"

    def swing(r, name):  # the validation checkpoints' range: how much the greedy policy moves
        vals = [v for _, v in r[name]["val_curve"]]
        return f"{100 * min(vals):.0f}-{100 * max(vals):.0f} %"

    lines = [
        f"Greedy success of the final table, same starts, {fov:g} deg camera. Budget = method 2's own "
        "search ticks; in brackets the range over the validation checkpoints (held-out starts, "
        "one every eighth of the budget).",
        "",
        "| seed | states | budget (ticks) | method 2 (its own Q) | its partition, Q-learned, same budget "
        "| its partition, long budget | hand grid (243 states"
        + (" + memory bins" if rows and rows[0]["hand_grid"].get("memory_bins") else "")
        + "), same budget |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        long = r["method2_partition_long"]
        lines.append(
            f"| {r['seed']} | {r['method2']['num_states']} | {r['method2_search_ticks']} "
            f"| {pct(r, 'method2')} | {pct(r, 'method2_partition')} ({swing(r, 'method2_partition')}) "
            f"| {pct(r, 'method2_partition_long')} ({swing(r, 'method2_partition_long')}; "
            f"{long['budget_ticks'] / 1e6:.1f}M ticks) | {pct(r, 'hand_grid')} ({swing(r, 'hand_grid')}) |"
        )
    if law:
        lines += [
            "",
            "The hand-written law on the same features, same starts: "
            + "; ".join(
                f"{k.replace('_', ' ')} {100 * v['success_rate']:.1f} % greedy, "
                f"{100 * v['success_rate_random_0.1']:.1f} % with 10 % random primitives"
                for k, v in law.items()
            )
            + ".",
        ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    parser = base_parser(NAME, __doc__.split("\n\n")[0])
    parser.add_argument(
        "--trials", type=positive_int, default=1110, help="method 2's learning trials"
    )
    parser.add_argument(
        "--eval-trials",
        type=positive_int,
        default=2000,
        help="starts every final policy is scored on",
    )
    parser.add_argument(
        "--data-capacity", type=positive_int, default=6144, help="method 2's data slots (static)"
    )
    parser.add_argument(
        "--region-capacity", type=positive_int, default=64, help="method 2's state slots (static)"
    )
    add_method2_args(parser)
    parser.add_argument(
        "--chunk", type=positive_int, default=10, help="trials per jitted call (progress bar)"
    )
    parser.add_argument(
        "--seeds", type=seed_list, default=[0, 1, 2], help="method 2 learners (PRNGKey(seed))"
    )
    parser.add_argument(
        "--val-trials",
        type=positive_int,
        default=1000,
        help="held-out starts for the tabular learners' validation curve",
    )
    parser.add_argument(
        "--long-budget",
        type=positive_int,
        default=5_120_000,
        help="ticks for the frozen partition's second, long Q-learning",
    )
    args = smoke_overrides(parser.parse_args(argv))
    if args.smoke:
        args.seeds, args.long_budget, args.val_trials = args.seeds[:1], 256 * 250, 50
    started = time.perf_counter()
    args.scene = "paper"  # the hand grid and the law read the paper scene's features and kinematics
    scene, params, cfg, trainer = setup(args)
    starts = ev.make_starts(scene, params, args.eval_trials, args.seed)
    val = ev.make_starts(
        scene, params, args.val_trials, args.seed + 1_000_003
    )  # as experiments.table1
    rows = [one_seed(args, scene, params, cfg, trainer, s, starts, val) for s in args.seeds]
    # The laws read the paper scene's own features; under a memory, its rungs are the ceiling's
    # (`python -m experiments.ceiling --param camera.fov_deg=65`: law_odometry, ...).
    law = laws(scene, params, starts) if args.memory == "lost_side" else None
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "reference.md").write_text(markdown(rows, args.fov, law))
    payload = {
        "rows": rows,
        "laws": law,
        "fov_deg": args.fov,
        "scene": args.scene,
        "seed": args.seed,
        "smoke": args.smoke,
        "memory": args.memory,
        "config": cfg,
        "params": params,
    }
    path = finish(args.out, payload, started)
    print(markdown(rows, args.fov, law))
    return {"path": str(path), **payload}


if __name__ == "__main__":
    run_cli(main)
