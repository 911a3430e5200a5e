"""A modern anchor: brax's own PPO on the soccer task, measured like the Table 1 rows.

    python -m experiments.ppo_anchor [--scene paper|mjx] [--seed 0] [--timesteps N] [--smoke] [--out DIR]

Trains `brax.training.agents.ppo.train` on the registered brax env `sensorseg_paper`
(`envs.paper_brax.PaperBraxEnv`, scene `paper`) or `sensorseg_soccer` (scene `mjx`), then runs the trained
policy on the same evaluation starts as `experiments.table1`
(`make_starts(scene, params, trials, seed)`) with the shared harness. The learning
curve is the success on Table 1's validation starts at each of PPO's evaluation
points (`policy_params_fn`), against the env steps trained so far. `search_ticks` is
every env step of training. Writes DIR/results.json and DIR/ppo_vs_table1.png.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path

from experiments.common import base_parser, finish, positive_float, positive_int, run_cli
from sensorseg_jax.envs.paper_brax import BraxPolicy, brax_training_compat
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.params import ParamError
from sensorseg_jax.results import to_jsonable
from sensorseg_jax.sensing import memory as MEM

TABLE1 = Path("results") / "table1" / "results.json"


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Arguments of `ppo.train` (names as there) plus the network sizes."""

    num_timesteps: int = (
        9_830_400  # 30 PPO training steps of 327,680 ticks: ~10 min on the shared 2-core CPU
    )
    num_envs: int = 1024
    episode_length: int = 500  # = SoccerParams.trial_ticks: the scene's own time-out ends it
    action_repeat: int = 4  # one decision per 4 ticks (132 ms), held in between
    unroll_length: int = 20
    batch_size: int = 512
    num_minibatches: int = 8
    num_updates_per_batch: int = 4
    num_evals: int = 11  # evaluation points of the learning curve (incl. step 0)
    num_resets_per_eval: int = (
        1  # fresh random starts each epoch (brax's AutoReset replays one per env)
    )
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-2
    discounting: float = 0.99
    gae_lambda: float = 0.95
    clipping_epsilon: float = 0.2
    normalize_observations: bool = True
    reward_scaling: float = 1.0
    max_grad_norm: float = 1.0
    log_training_metrics: bool = True  # training episodes' goal / out rates in `training_metrics`
    policy_hidden_layer_sizes: tuple = (64, 64)
    value_hidden_layer_sizes: tuple = (64, 64)
    trials: int = 5000
    val_trials: int = 1000
    goal_reward: float = 1.0
    out_reward: float = 0.0
    progress_reward: float = 0.0  # shaping (paper scene): reward per metre the ball nears the goal
    fov_deg: float | None = None  # paper scene's camera angle (None: the scene's 36 deg)
    # memory in the sensor vector (issue 23; `sensing.memory`): the observation carries it
    memory: str = "lost_side"

    @staticmethod
    def smoke() -> "PPOConfig":
        # One epoch of one training step: brax compiles its epoch once, the harness runs twice.
        return PPOConfig(
            num_timesteps=16 * 5 * 2 * 2,
            num_envs=16,
            action_repeat=2,
            unroll_length=5,
            batch_size=16,
            num_minibatches=2,
            num_updates_per_batch=1,
            num_evals=2,
            policy_hidden_layer_sizes=(8,),
            value_hidden_layer_sizes=(8,),
            trials=64,
            val_trials=32,
        )

    def train_kwargs(self) -> dict:
        keep = (
            "num_timesteps",
            "num_envs",
            "episode_length",
            "action_repeat",
            "unroll_length",
            "batch_size",
            "num_minibatches",
            "num_updates_per_batch",
            "num_evals",
            "num_resets_per_eval",
            "learning_rate",
            "entropy_cost",
            "discounting",
            "gae_lambda",
            "clipping_epsilon",
            "normalize_observations",
            "reward_scaling",
            "max_grad_norm",
            "log_training_metrics",
        )
        return {k: getattr(self, k) for k in keep}


def make_env(scene_name: str, cfg: PPOConfig, seed: int = 0):
    """(brax env, evaluation scene, params, obs encoder): the registered env and its own encoder."""
    import brax.envs

    import sensorseg_jax  # noqa: F401  (registers sensorseg_paper and sensorseg_soccer with brax)

    if scene_name == "paper":
        extra = {}
        if cfg.fov_deg is not None:
            from sensorseg_jax.scenes import scene_with_fov

            extra["scene"], extra["params"] = scene_with_fov("paper", cfg.fov_deg)
        if cfg.memory != "lost_side":  # the same memory (and odometry fit) as Table 1's rows
            from experiments.table1 import with_row_memory
            from sensorseg_jax.scenes import make_scene

            scene = extra.get("scene") or make_scene("paper")
            params = extra.get("params") or scene.default_params()
            extra["scene"] = with_row_memory(scene, params, cfg.memory, seed)
            extra["params"] = params
        env = brax.envs.get_environment(
            "sensorseg_paper",
            goal_reward=cfg.goal_reward,
            out_reward=cfg.out_reward,
            progress_reward=cfg.progress_reward,
            **extra,
        )
        return env, env.scene, env.params, env.observe
    if scene_name == "mjx":
        from sensorseg_jax.envs.brax_soccer import obs_vector

        if cfg.memory != "lost_side":
            raise ParamError("--memory applies to the paper scene (sensorseg_paper)")

        if cfg.fov_deg is not None:
            raise ParamError(
                "--fov applies to the paper scene (the MJX scene bakes its camera into its MJCF)"
            )

        if cfg.progress_reward or cfg.out_reward or cfg.goal_reward != 1.0:
            raise ValueError(
                "sensorseg_soccer has its own rewards (+1 goal, -1 out); leave the reward options default"
            )
        env = brax.envs.get_environment("sensorseg_soccer")
        return (
            env,
            env.scene,
            env.params,
            functools.partial(obs_vector, feature_ranges=env.scene.feature_ranges),
        )
    raise ValueError(f"--scene {scene_name!r}; choose paper or mjx")


def train_and_evaluate(scene_name: str, cfg: PPOConfig, seed: int, log=print) -> dict:
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    brax_training_compat()
    env, scene, params, encode = make_env(scene_name, cfg, seed)
    params = params.validate()
    starts = ev.make_starts(scene, params, cfg.trials, seed)
    val_starts = ev.make_starts(
        scene, params, cfg.val_trials, seed + 1_000_003
    )  # as experiments.table1
    policy_of = lambda make_policy, p, det=True: BraxPolicy(  # noqa: E731
        params=p,
        make_policy=make_policy,
        encode=encode,
        num_primitives=scene.num_primitives,
        action_repeat=cfg.action_repeat,
        deterministic=det,
    )
    curve, metrics_log = [], []
    t0 = time.perf_counter()
    eval_seconds = [0.0]

    def on_params(step, make_policy, p):
        te = time.perf_counter()
        det, sto = (
            ev.evaluate(scene, params, val_starts, policy_of(make_policy, p[:2], d))["success_rate"]
            for d in (True, False)
        )
        eval_seconds[0] += time.perf_counter() - te
        curve.append(
            {
                "ticks": int(step),
                "val_success_rate": det,
                "val_success_rate_stochastic": sto,
                "wall_seconds": time.perf_counter() - t0,
            }
        )
        log(
            f"ppo: {int(step):>11,d} ticks  val success {det:.3f} (mean action), {sto:.3f} (sampled)  "
            f"({time.perf_counter() - t0:.0f} s)"
        )

    def on_progress(step, metrics):
        metrics_log.append({"ticks": int(step), **{k: float(v) for k, v in metrics.items()}})

    network_factory = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=cfg.policy_hidden_layer_sizes,
        value_hidden_layer_sizes=cfg.value_hidden_layer_sizes,
    )
    make_policy, p, _ = ppo.train(
        env,
        **cfg.train_kwargs(),
        network_factory=network_factory,
        seed=seed,
        run_evals=False,
        progress_fn=on_progress,
        policy_params_fn=on_params,
    )
    wall = time.perf_counter() - t0
    # The row's policy: the mean action, unless sampling did better on the last validation point.
    deterministic = curve[-1]["val_success_rate"] >= curve[-1]["val_success_rate_stochastic"]
    result = ev.evaluate(scene, params, starts, policy_of(make_policy, p[:2], deterministic))
    return {
        "method": "ppo",
        "scene": scene_name,
        "search_ticks": curve[-1]["ticks"],
        **result,
        "wall_seconds": wall,
        "val_eval_seconds": eval_seconds[0],
        "train_seconds": wall - eval_seconds[0],
        "deterministic": deterministic,
        "learning": {"learning_curve": curve, "training_metrics": metrics_log},
        "action_encoding": (
            f"f32[{scene.num_primitives}] continuous (tanh-normal), primitive = argmax, held "
            f"{cfg.action_repeat} ticks; evaluated with the mean action or sampled, "
            "whichever did better on the last validation point"
        ),
    }


def figure(payload: dict, table1: dict | None, path: Path, others: dict | None = None) -> None:
    """PPO's validation curves (mean action, sampled), its test point, the Q-learning curve and
    the Table 1 points; `others` adds {label: results.json payload} of further PPO runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    shaped = payload["ppo_config"].get("progress_reward", 0.0) != 0.0
    runs = {"PPO, shaped reward" if shaped else "PPO, goal reward": payload, **(others or {})}
    for j, (label, run) in enumerate(runs.items()):
        curve = [
            c for c in run["learning"]["learning_curve"] if c["ticks"] > 0
        ]  # log axis: untrained point off
        color = ("C3", "C2", "C9", "C8")[j % 4]
        xs = [c["ticks"] for c in curve]
        ax.plot(
            xs,
            [c["val_success_rate"] for c in curve],
            "o-",
            color=color,
            label=f"{label}, val, mean action",
        )
        ax.plot(
            xs,
            [c["val_success_rate_stochastic"] for c in curve],
            "o:",
            color=color,
            alpha=0.6,
            label=f"{label}, val, sampled",
        )
        lo, hi = run["success_ci95"]
        ax.errorbar(
            [run["search_ticks"]],
            [run["success_rate"]],
            yerr=[[run["success_rate"] - lo], [hi - run["success_rate"]]],
            fmt="*",
            ms=14,
            color=color,
            label=f"{label}, 5000 test starts",
        )
    if table1 is not None:
        rows = {r["method"]: r for r in table1["rows"]}
        q = rows.get("previous_work", {}).get("learning", {}).get("learning_curve", [])
        if q:
            ax.plot(
                [c["ticks"] for c in q],
                [c["val_success_rate"] for c in q],
                "s-",
                color="C0",
                label="Q-learning (3^5 grid), val success",
            )
        for i, (name, r) in enumerate(rows.items()):
            lo, hi = r["success_ci95"]
            ax.errorbar(
                [r["search_ticks"]],
                [r["success_rate"]],
                yerr=[[r["success_rate"] - lo], [hi - r["success_rate"]]],
                fmt="D",
                ms=8,
                color=f"C{i + 4}",
                label=f"Table 1: {name}",
            )
    ax.set_xscale("log")
    ax.set_xlabel("search ticks (env steps of learning)")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(f"brax PPO vs the Table 1 rows (scene {payload['scene']})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = base_parser("ppo_anchor", __doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="paper", choices=("paper", "mjx"))
    parser.add_argument(
        "--timesteps", type=positive_int, default=None, help="PPO training budget in env steps"
    )
    parser.add_argument(
        "--num-evals",
        type=positive_int,
        default=None,
        help="learning-curve points (ppo.train num_evals)",
    )
    parser.add_argument(
        "--out-reward", type=float, default=None, help="reward when the ball or robot leaves"
    )
    parser.add_argument(
        "--progress-reward",
        type=float,
        default=None,
        help="shaping: reward per metre the ball comes closer to the goal (paper scene)",
    )
    parser.add_argument(
        "--fov",
        type=positive_float,
        default=None,
        help="paper scene: the camera's horizontal visual angle in degrees (default: the "
        "scene's 36, method 1's; 65 is the method 2 section's)",
    )
    parser.add_argument(
        "--memory",
        default="lost_side",
        choices=MEM.KINDS,
        help="paper scene: memory in the sensor vector the policy observes (docs/readings.md, "
        "Memory; Table 1's memory rows use odometry). lost_side: the paper's",
    )
    parser.add_argument(
        "--replot", action="store_true", help="only redraw the figure from DIR/results.json"
    )
    parser.add_argument(
        "--compare",
        action="append",
        default=[],
        metavar="LABEL=RESULTS_JSON",
        help="add another PPO run's curves to the figure (repeatable)",
    )
    parser.add_argument(
        "--table1", type=Path, default=TABLE1, help="Table 1 results to plot against"
    )
    args = parser.parse_args(argv)
    started = time.perf_counter()
    table1 = json.loads(args.table1.read_text()) if args.table1.exists() else None
    others = {
        label: json.loads(Path(p).read_text())
        for label, p in (c.split("=", 1) for c in args.compare)
    }
    if args.replot:
        figure(
            json.loads((args.out / "results.json").read_text()),
            table1,
            args.out / "ppo_vs_table1.png",
            others,
        )
        return
    cfg = PPOConfig.smoke() if args.smoke else PPOConfig()
    if args.timesteps is not None:
        cfg = dataclasses.replace(cfg, num_timesteps=args.timesteps)
    for field in ("num_evals", "out_reward", "progress_reward"):
        if getattr(args, field) is not None:
            cfg = dataclasses.replace(cfg, **{field: getattr(args, field)})
    if args.fov is not None:
        cfg = dataclasses.replace(cfg, fov_deg=args.fov)
    cfg = dataclasses.replace(cfg, memory=args.memory)
    row = train_and_evaluate(args.scene, cfg, args.seed)
    payload = {
        **row,
        "ppo_config": cfg,
        "seed": args.seed,
        "smoke": args.smoke,
        "table1_rows": None
        if table1 is None
        else [
            {k: r[k] for k in ("method", "search_ticks", "success_rate", "success_ci95")}
            for r in table1["rows"]
        ],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    figure(
        json.loads(json.dumps(to_jsonable(payload))), table1, args.out / "ppo_vs_table1.png", others
    )
    path = finish(args.out, payload, started)
    lo, hi = row["success_ci95"]
    print(
        f"ppo: success {100 * row['success_rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] after "
        f"{row['search_ticks']:,d} ticks, {row['wall_seconds']:.0f} s; wrote {path}"
    )


if __name__ == "__main__":
    run_cli(main)
