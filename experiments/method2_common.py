"""What the method 2 experiments share: their flags, the setup chain, training, evaluation,
the learning-curve figure and the per-trial results.

`setup(args)` is the chain every one of them runs once: the scene with the camera of `--fov`
(`sensorseg_jax.scenes.scene_with_fov`), its `--memory` (`scenes.memory.with_memory`; the
paper's lost side gives the scene itself), the `Method2Config` of the flags (`build_config`,
plus `--set` overrides: `parse_set`) and its trainer. The one measure of "the last 110 trials"
is `sensorseg_jax.learning.curves.headline`.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from experiments.common import nonneg_int, positive_float, positive_int
from sensorseg_jax.learning.curves import headline, last20, last20_rate, learning_ends
from sensorseg_jax.learning.evaluation import evaluate, make_starts
from sensorseg_jax.methods import method2 as m2
from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes import scene_names, scene_with_fov
from sensorseg_jax.scenes.memory import memory_key, with_memory
from sensorseg_jax.sensing.memory import KINDS, MemoryConfig

FOV_DEG = 65.0  # the method 2 section: "its narrow angle of view (65 deg)"
KEEP_RULES = ("best", "final")  # which learner is scored (--keep)
VALIDATION_SEED_OFFSET = 1_000_003  # validation starts: seed + this, as Table 1's baseline

# Under --smoke, each of these budget flags an experiment has is capped at (smoke_overrides).
SMOKE_CAPS = {
    "trials": 30,
    "eval_trials": 100,
    "explore_eval_trials": 50,
    "diag_trials": 20,
    "val_trials": 50,
}


def add_common_args(
    parser,
    trials: int,
    data_capacity: int = 6144,
    region_capacity: int = 64,
    eval_trials: int = 5000,
    explore_eval_trials: int = 1000,
):
    """The flags of a method 2 learning run: scene, budgets, capacities and `add_method2_args`."""
    parser.add_argument("--scene", default="paper", choices=scene_names(), help="scene engine")
    parser.add_argument("--trials", type=positive_int, default=trials, help="learning trials")
    parser.add_argument(
        "--eval-trials",
        type=positive_int,
        default=eval_trials,
        help="trials of the final greedy policy",
    )
    parser.add_argument(
        "--data-capacity", type=positive_int, default=data_capacity, help="data slots (static)"
    )
    parser.add_argument(
        "--region-capacity", type=positive_int, default=region_capacity, help="state slots (static)"
    )
    add_method2_args(parser)
    parser.add_argument(
        "--chunk", type=positive_int, default=10, help="trials per jitted call (progress bar)"
    )
    parser.add_argument(
        "--explore-eval-trials",
        type=nonneg_int,
        default=explore_eval_trials,
        help="trials of the final policy with the learner's 10 %% random actions (0: skip)",
    )
    parser.add_argument(
        "--diag-trials",
        type=nonneg_int,
        default=500,
        help="greedy trials traced tick by tick for the time-out diagnosis (0: skip)",
    )
    return parser


def add_checkpoint_args(parser):
    """The flags of the scored policy's choice (`Checkpoints`): fig13's."""
    parser.add_argument(
        "--checkpoint-every",
        type=nonneg_int,
        default=110,
        help="score the greedy policy on held-out validation starts every this many trials "
        "and after the last (best a multiple of --chunk; 0: no checkpoints, --keep final)",
    )
    parser.add_argument(
        "--val-trials",
        type=positive_int,
        default=500,
        help="validation starts per checkpoint (drawn from seed + 1000003, never the evaluation's)",
    )
    parser.add_argument(
        "--keep",
        default="best",
        choices=KEEP_RULES,
        help="the policy that is scored: the checkpoint of best validation success ('best', "
        "as Table 1's baseline keeps its Q-table) or the learner after the last trial ('final'); "
        "both are evaluated and reported",
    )
    return parser


def add_method2_args(parser):
    """The readings of method 2 that the experiments expose (defaults: Method2Config, FOV_DEG),
    and the memory in the sensor vector."""
    d = m2.Method2Config
    parser.add_argument(
        "--fov",
        type=positive_float,
        default=FOV_DEG,
        help="camera's horizontal visual angle in degrees: 65 is the method 2 section's "
        "'narrow angle of view (65 deg)'; 36 (method 1's Simulation II) is the ablation",
    )
    parser.add_argument(
        "--memory",
        default="lost_side",
        choices=KINDS,
        help="what the sensor vector keeps of an object out of view: lost_side is the paper's "
        "memory (the side the object was lost to); the others extend the sensor vector "
        "(docs/readings.md, Memory)",
    )
    parser.add_argument(
        "--action-set",
        default=d.action_set,
        choices=m2.ACTION_SETS,
        help="the actions: 'primitives' = the 8 primitives, each repeated until the state "
        "changes; 'goal' adds Eq. (3) with s_d = the view before a goal; 'targets' = "
        "Eq. (3) with s_d = another state's centroid (sensorseg_jax.methods.method2)",
    )
    parser.add_argument(
        "--reward-on",
        default=d.reward_on,
        choices=m2.REWARD_ON,
        help="where the paper's '-0.1 otherwise' is paid: every action ('action'), only "
        "at a failure, ball or robot out ('failure'), or at failures and time-outs "
        "('failure_timeout'); a goal always pays 1",
    )
    parser.add_argument(
        "--failure-value",
        default=d.failure_value,
        choices=m2.FAILURE_VALUES,
        help="Q target of the action that ended in a failure: -0.1 once ('once') or "
        "-0.1 for ever, -0.1 / (1 - gamma) ('forever')",
    )
    parser.add_argument(
        "--outcome-label",
        default=d.outcome_label,
        choices=m2.OUTCOME_LABELS,
        help="policy B's 'desirable or undesirable result' of an action: whether that action "
        "itself ended in the goal ('action'), whether its trial did ('trial'), or whether "
        "it led to a state of higher value max_a Q, or the goal ('value')",
    )
    parser.add_argument(
        "--gamma", type=float, default=d.gamma, help="discount factor of Q-learning"
    )
    parser.add_argument(
        "--max-action-ticks",
        type=positive_int,
        default=d.max_action_ticks,
        help="cap on one action's length in ticks (an action lasts until the state "
        "changes, or this many ticks); 500 = a whole trial, i.e. no cap",
    )
    parser.add_argument(
        "--tie-break",
        default=d.tie_break,
        choices=m2.TIE_BREAKS,
        help="greedy choice among actions of equal Q (e.g. the untried ones, Q = 0): a "
        "random one, or the first in index order (forward first)",
    )
    parser.add_argument(
        "--q-init",
        default=d.q_init,
        choices=m2.Q_INITS,
        help="Q of a state-action before any update: 0 ('zero'), or the value of the "
        "paper's '-0.1 otherwise' for ever, -0.1 / (1 - gamma) ('otherwise')",
    )
    return parser


def _typed(key: str, current, text: str):
    """`text` read as the type of the field's current value (`key` names it in errors)."""
    if isinstance(current, str):
        return text
    if isinstance(current, (bool, np.bool_)):
        word = text.strip().lower()
        if word in ("true", "1"):
            return True
        if word in ("false", "0"):
            return False
        raise ParamError(f"--set {key}={text!r}: expected true or false")
    if isinstance(current, (int, float, np.integer, np.floating)):
        try:
            value = float(text)
        except ValueError:
            raise ParamError(f"--set {key}={text!r}: expected a number") from None
        if isinstance(current, (int, np.integer)):
            if not value.is_integer():
                raise ParamError(f"--set {key}={text!r}: expected an int")
            return type(current)(int(value))
        return type(current)(value)
    raise ParamError(
        f"--set {key}: a {type(current).__name__} field cannot be set from the command line"
    )


def parse_set(cfg: m2.Method2Config, items) -> m2.Method2Config:
    """`cfg` with `name=value` (a Method2Config field) and `split.name=value` (a field of its
    SplitRule) overrides, each value read as its field's type (bools: true / false); validated.
    An unknown field, a malformed item or an unreadable value raises a ParamError naming it."""
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not key:
            raise ParamError(f"--set {item!r}: expected name=value or split.name=value")
        head, _, name = key.rpartition(".")
        if head not in ("", "split"):
            raise ParamError(
                f"--set {key}: only Method2Config fields (name=value) and its split rule's "
                "(split.name=value) can be set"
            )
        owner = cfg.split if head else cfg
        names = [f.name for f in dataclasses.fields(owner)]
        if name not in names:
            raise ParamError(
                f"--set {key}: {type(owner).__name__} has no field {name!r}; fields: "
                + ", ".join(names)
            )
        current = getattr(owner, name)
        if dataclasses.is_dataclass(current):
            raise ParamError(
                f"--set {key}: a {type(current).__name__}; set its fields, e.g. "
                f"{key}.{dataclasses.fields(current)[0].name}=VALUE"
            )
        value = _typed(key, current, text)
        if head:
            cfg = cfg.replace(split=cfg.split.replace(**{name: value}))
        else:
            cfg = cfg.replace(**{name: value})
    return cfg.validate()


def build_config(args, overrides=()) -> m2.Method2Config:
    """The Method2Config of the flags (under --smoke with small capacities), then `overrides`
    (`parse_set` items). Flags a parser lacks (the stand-in has no capacities, fig13 no --eps)
    keep Method2Config's defaults."""
    d = m2.Method2Config
    cfg = m2.Method2Config(
        num_trials=args.trials,
        eps=getattr(args, "eps", d.eps),
        action_set=args.action_set,
        data_capacity=getattr(args, "data_capacity", d.data_capacity),
        region_capacity=getattr(args, "region_capacity", d.region_capacity),
        reward_on=args.reward_on,
        failure_value=args.failure_value,
        gamma=args.gamma,
        max_action_ticks=args.max_action_ticks,
        outcome_label=args.outcome_label,
        tie_break=args.tie_break,
        q_init=args.q_init,
    )
    cfg = (cfg.smoke() if args.smoke else cfg).validate()
    return parse_set(cfg, overrides) if overrides else cfg


def smoke_overrides(args, **caps):
    """Under --smoke, cap each budget flag that `args` has at SMOKE_CAPS (`caps` replace or add
    caps, e.g. seeds=2)."""
    if args.smoke:
        for name, cap in {**SMOKE_CAPS, **caps}.items():
            if hasattr(args, name):
                setattr(args, name, min(getattr(args, name), cap))
    return args


def memory_scene(args, scene, params):
    """`scene` with the `--memory` of `args` (lost_side: `scene` itself), fitted on `params`."""
    return with_memory(scene, MemoryConfig(kind=args.memory), params, memory_key(args.seed))


def setup(args, overrides=(), world=None, params_after=None, change_trial=None):
    """(scene, params, cfg, trainer) of the flags: the scene with the camera of --fov, `world`
    (params -> params, e.g. world-reading overrides) applied to its params, its --memory; the
    config of `build_config(args, overrides)`; and `m2.make_trainer` on them (with
    `params_after(params)` from trial `change_trial` on, when given: Fig. 15)."""
    cfg = build_config(args, overrides)
    scene, params = scene_with_fov(args.scene, args.fov)
    if world is not None:
        params = world(params)
    scene = memory_scene(args, scene, params)
    change = {}
    if params_after is not None:
        change = {"params_after": params_after(params), "change_trial": change_trial}
    trainer = m2.make_trainer(cfg, scene, params, **change)
    return scene, params, cfg, trainer


class Checkpoints:
    """The greedy policy scored on held-out validation starts every `every` trials while the
    learner learns (`train_with_progress(..., checkpoints=...)`); `best` is the learner of the
    highest validation success (the earliest among equals), as Table 1's baseline keeps its
    Q-table (`QConfig.keep="best"`). The evaluation starts are never used to choose."""

    def __init__(self, scene, params, cfg: m2.Method2Config, every: int, trials: int, seed: int):
        self.scene, self.params, self.cfg, self.every = scene, params, cfg, int(every)
        self.starts = make_starts(scene, params, trials, seed + VALIDATION_SEED_OFFSET)
        self.log: list[dict] = []
        self.best, self.best_rate, self.best_trial = None, -1.0, None

    def due(self, trials_done: int, num_trials: int) -> bool:
        return self.every > 0 and (trials_done % self.every == 0 or trials_done == num_trials)

    def offer(self, trials_done: int, learner) -> float:
        policy = m2.Method2Policy.from_learner(learner, self.scene, self.cfg)
        rate = evaluate(self.scene, self.params, self.starts, policy)["success_rate"]
        self.log.append({"trial": trials_done, "val_success_rate": rate})
        if rate > self.best_rate:
            self.best, self.best_rate, self.best_trial = learner, rate, trials_done
        return rate

    def summary(self) -> dict:
        return {
            "every_trials": self.every,
            "val_trials": int(self.starts.t.shape[0]),
            "val_seed_offset": VALIDATION_SEED_OFFSET,
            "curve": self.log,
            "best_trial": self.best_trial,
            "best_val_success_rate": self.best_rate,
        }


def train_with_progress(
    trainer: m2.Trainer,
    key,
    num_trials: int,
    chunk: int,
    desc: str,
    snapshot_at: int | None = None,
    checkpoints: Checkpoints | None = None,
):
    """Run the learner in jitted chunks of trials under a tqdm bar.

    Returns (learner, metrics as numpy arrays over all trials, learner after
    `snapshot_at` trials or None). Chunking does not change the run (trial t draws
    from fold_in(key, t)). `checkpoints` is offered the learner every `checkpoints.every`
    trials and after the last.
    """
    run = jax.jit(trainer.run)
    learner, parts, snapshot = trainer.init(), [], None
    bounds = set(range(0, num_trials, chunk)) | {num_trials}
    if snapshot_at is not None and 0 < snapshot_at < num_trials:
        bounds.add(snapshot_at)
    if checkpoints is not None and checkpoints.every > 0:
        bounds |= set(range(checkpoints.every, num_trials, checkpoints.every))
    bounds = sorted(bounds)
    with tqdm(total=num_trials, desc=desc, unit="trial") as bar:
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            learner, metrics = run(learner, key, jnp.arange(lo, hi))
            parts.append(jax.tree.map(np.asarray, metrics))
            if hi == snapshot_at:
                snapshot = learner
            if checkpoints is not None and checkpoints.due(hi, num_trials):
                bar.set_description(f"{desc} (validating)")
                checkpoints.offer(hi, learner)
                bar.set_description(desc)
            bar.update(hi - lo)
            bar.set_postfix(
                states=int(parts[-1].num_states[-1]),
                data=int(parts[-1].num_data[-1]),
                goals=int(sum(int(p.success.sum()) for p in parts)),
            )
    metrics = jax.tree.map(lambda *xs: np.concatenate(xs), *parts)
    return learner, metrics, snapshot


def evaluate_policy(scene, params, learner, cfg, num_trials: int, seed: int, explore: float = 0.0):
    """The shared harness on `num_trials` starts from `seed`; None when num_trials is 0."""
    if num_trials <= 0:
        return None
    policy = m2.Method2Policy.from_learner(learner, scene, cfg, explore)
    starts = make_starts(scene, params, num_trials, seed)
    t0 = time.perf_counter()
    out = evaluate(scene, params, starts, policy, seed)
    out["eval_wall_seconds"] = time.perf_counter() - t0
    return out


def per_trial_payload(metrics) -> dict:
    """A run's per-trial learning curve and totals, as results.json keeps them."""
    return {
        "trials": int(len(metrics.success)),
        "success": metrics.success.astype(int).tolist(),
        "success_last20": [round(float(v), 4) for v in last20_rate(metrics.success)],
        "success_last20_count": last20(metrics.success).tolist(),
        "headline": headline(metrics.success),
        "learning_ends_last_110": learning_ends(metrics.event[-110:]),
        "num_states": metrics.num_states.tolist(),
        "num_observed_states": metrics.num_observed_states.tolist(),
        "num_data_per_trial": metrics.num_data.tolist(),
        "ticks_per_trial": metrics.ticks.tolist(),
        "final_num_states": int(metrics.num_states[-1]),
        "final_num_observed_states": int(metrics.num_observed_states[-1]),
        "num_data": int(metrics.num_data[-1]),
        "search_ticks": int(metrics.ticks.sum()),
        "learning_successes": int(metrics.success.sum()),
        "splits": {
            "policy_a": int(metrics.splits_a.sum()),
            "policy_b": int(metrics.splits_b.sum()),
            "refused": int(metrics.refused.sum()),
        },
    }


def plot_learning(
    path: Path,
    metrics,
    title: str,
    change_trial: int | None = None,
    greedy: float | None = None,
    greedy_trials: int | None = None,
    greedy_label: str = "final greedy policy",
    checkpoints: list[dict] | None = None,
) -> None:
    """Fig. 13 / 15: success rate in the last 20 trials while learning (10 % random actions) and
    the number of states; `greedy`: the scored greedy policy's success (`greedy_label` says
    which); `checkpoints`: the greedy policy's validation success at each checkpoint
    (`Checkpoints.log`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = np.arange(1, len(metrics.success) + 1)
    fig, ax = plt.subplots(figsize=(7.5, 4.0))
    ax.plot(
        trials,
        last20_rate(metrics.success),
        color="tab:blue",
        lw=1.0,
        label="success rate, last 20 trials (learning, 10 % random)",
    )
    ax.set_xlabel("trial")
    ax.set_ylabel("success rate in the last 20 trials", color="tab:blue")
    ax.set_ylim(0, 1)
    if greedy is not None:
        ax.axhline(
            greedy,
            color="tab:green",
            ls=":",
            lw=1.5,
            label=f"{greedy_label}: {greedy:.1%}"
            + (f" of {greedy_trials} trials" if greedy_trials else ""),
        )
    if checkpoints:
        ax.plot(
            [c["trial"] for c in checkpoints],
            [c["val_success_rate"] for c in checkpoints],
            "o",
            color="tab:green",
            ms=4,
            label="greedy policy at each checkpoint (validation starts)",
        )
    ax.legend(loc="upper left", fontsize=8)
    ax2 = ax.twinx()
    ax2.plot(trials, metrics.num_states, color="tab:red", lw=1.5, label="number of states")
    ax2.set_ylabel("number of states", color="tab:red")
    ax2.set_ylim(0, max(int(metrics.num_states.max()) + 2, 5))
    if change_trial is not None:
        ax.axvline(change_trial, color="k", ls="--", lw=1)
        ax.text(change_trial, 0.7, " ball diameter x2", va="top", fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
