"""Figs. 13 and 14: method 2 (incremental segmentation with local models) learning to shoot.

One learner on the paper scene for 1110 trials: per trial, successes in the last 20
trials and the number of states (Fig. 13); then the final greedy policy over 5000
evaluation trials of the shared harness, and the state space in (ball size x1,
goal size x3) with ball and goal centred and the goal frontal, x2 = x4 = x5 = 0 (Fig. 14).
What the method 2 experiments share (flags, setup, training, evaluation, per-trial results) is
in `experiments.method2_common`; here is Fig. 13 / 14's own: the state slice, the time-out
diagnosis and the Q-table summary.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import base_parser, finish, run_cli
from experiments.method2_common import (
    Checkpoints,
    add_checkpoint_args,
    add_common_args,
    evaluate_policy,
    per_trial_payload,
    plot_learning,
    setup,
    smoke_overrides,
    train_with_progress,
)
from sensorseg_jax.learning.evaluation import make_starts
from sensorseg_jax.methods import method2 as m2
from sensorseg_jax.plotting.states import state_map_figure
from sensorseg_jax.scenes import TIMEOUT
from sensorseg_jax.sensing.obs import Obs

NAME = "fig13_incremental"


def abbreviation(name: str) -> str:
    """forward -> F, fwd_left -> FL, back_right -> BR, spin_left -> SL."""
    return "".join(part[0].upper() for part in name.split("_"))


def ball_goal_plane(scene, n1: int = 136, n3: int = 121):
    """The paper's slice (Figs. 8, 14, 18): a grid over ball size x1 and goal size x3 with
    ball and goal centred and the goal frontal (x2 = x4 = x5 = 0). Returns (x1, x3,
    vectors f32[n3 * n1, m], row-major with x3 along the rows)."""
    (lo1, hi1), (lo3, hi3) = scene.feature_ranges[0], scene.feature_ranges[2]
    x1, x3 = np.linspace(lo1, hi1, n1), np.linspace(lo3, hi3, n3)
    g1, g3 = np.meshgrid(x1, x3)
    x = np.zeros(g1.shape + (scene.obs_dim,), np.float32)
    x[..., 0], x[..., 2] = g1, g3
    return x1, x3, jnp.asarray(x.reshape(-1, scene.obs_dim))


def state_slice(policy: m2.Method2Policy, scene, n1: int = 136, n3: int = 121):
    """States and the greedy first primitive over the ball-goal plane, both in view."""
    x1, x3, x = ball_goal_plane(scene, n1, n3)
    n = x.shape[0]
    obs = Obs(x=x, visible=jnp.ones((n, 2), bool), side=jnp.ones((n, 2), jnp.int32))

    def one(o):
        prim, carry = policy.act(policy.init(o), o, jax.random.PRNGKey(0))
        return carry.state, prim, carry.action

    states, prims, actions = jax.jit(jax.vmap(one))(obs)
    shape = (x3.size, x1.size)
    return (
        x1,
        x3,
        np.asarray(states).reshape(shape),
        np.asarray(prims).reshape(shape),
        np.asarray(actions).reshape(shape),
    )


def plot_state_slice(path: Path, policy: m2.Method2Policy, scene, title: str) -> dict:
    x1, x3, states, prims, actions = state_slice(policy, scene)
    R, M = policy.target_ok.shape[0], policy.num_primitives
    names = [abbreviation(n) for n in scene.primitive_names]
    texts = {}
    for k in np.unique(states):
        sel = states == k
        a = int(np.bincount(actions[sel]).argmax())
        p = names[int(np.bincount(prims[sel]).argmax())]
        texts[k] = f"{k}\n" + (p if R <= a < R + M else (f"{p}*" if a == R + M else f"{p}>{a}"))
    # Representatives near the slice (ball and goal roughly centred, goal roughly frontal).
    z = np.asarray(policy.data.s)
    near = (
        np.asarray(policy.data.valid & policy.data.observed)
        & (np.abs(z[:, 1]) < 0.05)
        & (np.abs(z[:, 3]) < 0.05)
        & (np.abs(z[:, 4]) < 0.1)
    )
    scale = np.asarray(scene.feature_scale)
    info = state_map_figure(
        x1,
        x3,
        states,
        texts,
        path,
        title,
        scene.feature_names[0] + " [px]",
        scene.feature_names[2] + " [px]",
        points=(z[near, 0] * scale[0], z[near, 2] * scale[2], "representatives near the slice"),
    )
    return {**info, "representatives_near_slice": int(near.sum())}


def trace_policy(scene, params, starts, policy, seed: int = 0):
    """Every evaluation trial tick by tick for `trial_ticks` ticks: per tick the state, the action,
    whether a new action was chosen, the objects in view and the event (after the tick)."""
    ticks = int(params.trial_ticks)

    def one(start, key):
        def body(c, k):
            s, pc = c
            prim, pc = policy.act(pc, s.obs, k)
            rec = (pc.state, pc.action, pc.ticks == 1, s.obs.visible, prim)
            s = scene.step(s, prim, params)
            return (s, pc), (*rec, s.event)

        _, out = jax.lax.scan(body, (start, policy.init(start.obs)), jax.random.split(key, ticks))
        return out

    keys = jax.random.split(jax.random.PRNGKey(seed), starts.t.shape[0])
    return [np.asarray(a) for a in jax.jit(jax.vmap(one))(starts, keys)]


def _period(seq, max_period: int = 6, reps: int = 3):
    """Smallest p <= max_period with the last reps * p items of seq repeating with period p, else None."""
    for p in range(1, max_period + 1):
        tail = seq[-reps * p :]
        if len(tail) == reps * p and all(tail[k] == tail[k - p] for k in range(p, len(tail))):
            return p
    return None


def timeout_diagnosis(scene, params, policy, num_trials: int, seed: int, top: int = 6) -> dict:
    """Why greedy trials time out. Each timed-out trial's second half (its last `trial_ticks` / 2
    ticks) is read as its sequence of actions, (state, action) pairs. 'cycle': the last actions
    repeat with a period of 1 to 6 actions (period 1: one state, its action ends by the cap and is
    chosen again; period 2: two states, each action leading back to the other); 'wander': no short
    period. Per cycle, the states and actions (the commonest are listed), ticks per action, and
    how much of it had ball and goal in view."""
    if num_trials <= 0:
        return None
    starts = make_starts(scene, params, num_trials, seed)
    state, action, new, visible, prim, event = trace_policy(scene, params, starts, policy, seed)
    T = state.shape[1]
    timed_out = np.nonzero(event[:, -1] == TIMEOUT)[0]
    names = scene.primitive_names
    R, M = policy.target_ok.shape[0], policy.num_primitives

    def action_name(a, p):
        return (
            names[p]
            if R <= a < R + M
            else (f"{names[p]} (Eq. 3, goal view)" if a == R + M else f"to state {a}")
        )

    periods, loops, lengths, in_view, n_states = {}, {}, [], [], []
    for i in timed_out:
        half = slice(T // 2, T)
        st, ac, nw, pr = state[i, half], action[i, half], new[i, half], prim[i, half]
        at = np.nonzero(nw)[0]
        seq = [(int(st[j]), action_name(int(ac[j]), int(pr[j]))) for j in at]
        n_states.append(int(np.unique(st).size))
        p = _period(seq)
        periods[str(p or "wander")] = periods.get(str(p or "wander"), 0) + 1
        if p is None:
            continue
        key = " -> ".join(f"s{a}:{b}" for a, b in sorted(set(seq[-p:])))
        loops[key] = loops.get(key, 0) + 1
        lengths.append((T - T // 2) / max(len(seq), 1))
        in_view.append(float(np.mean(np.all(visible[i, half], -1))))
    n = max(len(timed_out), 1)
    cyc = sum(v for k, v in periods.items() if k != "wander")
    return {
        "trials": int(num_trials),
        "timeouts": int(len(timed_out)),
        "cycle_share": cyc / n,
        "period_counts": dict(sorted(periods.items())),
        "mean_states_in_second_half": float(np.mean(n_states)) if n_states else None,
        "ticks_per_action_in_cycles": float(np.mean(lengths)) if lengths else None,
        "share_of_cycle_ticks_with_ball_and_goal_in_view": float(np.mean(in_view))
        if in_view
        else None,
        "commonest_cycles": sorted(loops.items(), key=lambda kv: -kv[1])[:top],
    }


def q_table_summary(learner: m2.Learner, cfg: m2.Method2Config, scene) -> dict:
    """What the final Q-table can tell apart. Per state: its data (and how many have ball and goal
    in view), its Q over the repeated primitives and the goal approach, and the best and the spread
    (best - worst) of those it can choose (the approach only where ball and goal are in view), and
    its Q updates per action (`Learner.updates`; a split's two halves both keep the parent's).
    `initial_q` is where every value starts; an action never on a path to a goal stays near it
    (docs/results.md, "Method 2's readings, measured": q_init)."""
    R, M = cfg.region_capacity, scene.num_primitives
    names = list(scene.primitive_names) + ["approach (Eq. 3)"]
    Q = np.asarray(learner.Q)[:, R : R + M + 1]
    updates = np.asarray(learner.updates)[:, R : R + M + 1]
    d = learner.data
    valid, region, observed = (np.asarray(a) for a in (d.valid, d.region, d.observed))
    states = []
    for r in range(int(learner.num_regions)):
        mine = valid & (region == r)
        seen = int((mine & observed).sum())
        q = Q[r] if seen else Q[r, :M]  # the approach needs ball and goal in view
        states.append(
            {
                "state": r,
                "data": int(mine.sum()),
                "observed_data": seen,
                "q": [round(float(v), 4) for v in Q[r]],
                "updates": [int(v) for v in updates[r]],
                "best": names[int(np.argmax(q))],
                "best_q": float(q.max()),
                "spread": float(q.max() - q.min()),
            }
        )
    spreads = [st["spread"] for st in states]
    return {
        "actions": names,
        "initial_q": float(m2.initial_q(cfg)),
        "states": states,
        "median_spread": float(np.median(spreads)) if spreads else None,
        "states_with_best_q_above_minus_0.5": int(sum(st["best_q"] > -0.5 for st in states)),
    }


def scored_label(keep: str, after_trials: int) -> str:
    what = "best-validation checkpoint" if keep == "best" else "final"
    return f"greedy policy scored ({what}, after {after_trials} trials)"


def main(argv=None) -> dict:
    parser = add_common_args(base_parser(NAME, __doc__.splitlines()[0]), trials=1110)
    add_checkpoint_args(parser)
    args = smoke_overrides(parser.parse_args(argv))
    started = time.perf_counter()
    scene, params, cfg, trainer = setup(args)
    t0 = time.perf_counter()
    ckpt = Checkpoints(scene, params, cfg, args.checkpoint_every, args.val_trials, args.seed)
    final, metrics, _ = train_with_progress(
        trainer,
        jax.random.PRNGKey(args.seed),
        args.trials,
        args.chunk,
        "method 2",
        checkpoints=ckpt,
    )
    train_wall = time.perf_counter() - t0
    capacity = m2.check_capacity(cfg, metrics)
    keep = args.keep if ckpt.best is not None else "final"
    scored_after = ckpt.best_trial if keep == "best" else args.trials
    learner = ckpt.best if keep == "best" else final
    ev = evaluate_policy(scene, params, learner, cfg, args.eval_trials, args.seed + 1)
    ev_final = (
        ev
        if learner is final
        else evaluate_policy(scene, params, final, cfg, args.eval_trials, args.seed + 1)
    )
    ev_x = evaluate_policy(
        scene, params, learner, cfg, args.explore_eval_trials, args.seed + 1, cfg.explore
    )
    policy = m2.Method2Policy.from_learner(learner, scene, cfg)
    t0 = time.perf_counter()
    diag = timeout_diagnosis(scene, params, policy, args.diag_trials, args.seed + 1)
    diag_wall = time.perf_counter() - t0

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    payload = per_trial_payload(metrics)
    plot_learning(
        out / "fig13.png",
        metrics,
        f"Method 2 on the {args.scene} scene ({args.fov:g} deg camera): success in the last 20 "
        "trials and states",
        greedy=ev["success_rate"],
        greedy_trials=ev["trials"],
        greedy_label=scored_label(keep, scored_after),
        checkpoints=ckpt.log,
    )
    slice_info = plot_state_slice(
        out / "fig14.png",
        policy,
        scene,
        f"Method 2 states after {args.trials} trials, x2 = x4 = x5 = 0\n"
        "label: state id, greedy primitive (* = by Eq. (3), goal approach)",
    )
    payload.update(
        {
            "success_rate": ev["success_rate"],
            "success_ci95": ev["success_ci95"],
            "eval": ev,
            "scored_policy": keep,
            "scored_after_trials": scored_after,
            "scored_num_states": int(learner.num_regions),
            "scored_num_observed_states": int(np.sum(np.asarray(learner.target_ok))),
            "eval_final": ev_final,
            "checkpoints": ckpt.summary(),
            "success_rate_with_exploration": ev_x and ev_x["success_rate"],
            "eval_with_exploration": ev_x,
            "goal_views_seen": float(learner.goal_count),
            "fig14": slice_info,
            "capacity": capacity,
            "timeout_diagnosis": diag,
            "q_table": q_table_summary(learner, cfg, scene),
            "q_table_final": q_table_summary(final, cfg, scene),
            "fov_deg": args.fov,
            "scene": args.scene,
            "seed": args.seed,
            "smoke": args.smoke,
            "memory": args.memory,
            "config": cfg,
            "params": params,
            "train_wall_seconds": train_wall,
            "diagnosis_wall_seconds": diag_wall,
            "figures": ["fig13.png", "fig14.png"],
        }
    )
    path = finish(out, payload, started)
    print(
        f"method 2, {args.trials} trials on {args.scene} ({args.fov:g} deg): success in the last 20 trials "
        f"{payload['headline']['success_last20_mean']:.3f} (mean over trials {payload['headline']['trials']}); "
        f"{payload['learning_successes']} goals while "
        f"learning, {payload['final_num_states']} states ({payload['final_num_observed_states']} with ball "
        f"and goal in view), {payload['num_data']} data, {payload['search_ticks']} ticks; greedy policy "
        f"({keep}, after {payload['scored_after_trials']} trials) success {ev['success_rate']:.3f} "
        f"over {ev['trials']} trials (final: {ev_final['success_rate']:.3f})"
        + (
            f" ({ev_x['success_rate']:.3f} over {ev_x['trials']} with the learner's {cfg.explore:.0%} random "
            "actions)"
            if ev_x
            else ""
        )
        + f" -> {path}"
    )
    return payload


if __name__ == "__main__":
    run_cli(main)
