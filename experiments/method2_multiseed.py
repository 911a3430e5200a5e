"""Method 2 probes over several seeds at once (vmapped learners), for readings that single runs cannot settle.

    python -m experiments.method2_multiseed [fig13 flags] [--seeds 4] [--ev 300] [--set split.var_threshold=0.001] --tag NAME

One line per call: success over the last 110 learning trials (10 % random actions) per seed and
mean, greedy success over --ev starts per seed, states, how the last 110 learning trials ended.
Seeds are PRNGKey(100 + b). Used for the multi-seed numbers of docs/results.md ("Method 2's readings, measured";
results/method2_readings/multiseed.txt).
"""

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments import fig13_incremental as f13
from experiments.common import base_parser
from sensorseg_jax.methods import method2 as m2

flags = sys.argv[1:]
parser = f13.add_common_args(base_parser("x", ""), trials=600)
parser.add_argument("--seeds", type=int, default=4)
parser.add_argument("--ev", type=int, default=300)
parser.add_argument(
    "--set", nargs="*", default=[]
)  # cfg overrides name=value (floats), split.name=value
parser.add_argument("--tag", default="")
args = parser.parse_args(flags)
scene, params = f13.scene_with_fov(args.scene, args.fov)
cfg = f13.build_config(args)
for kv in args.set:
    k, v = kv.split("=")
    if k.startswith("split."):
        cfg = cfg.replace(
            split=cfg.split.replace(**{k[6:]: type(getattr(cfg.split, k[6:]))(float(v))})
        )
    else:
        cur = getattr(cfg, k)
        cfg = cfg.replace(
            **{
                k: (
                    v
                    if isinstance(cur, str)
                    else type(cur)(float(v))
                    if not isinstance(cur, bool)
                    else v == "true"
                )
            }
        )
cfg = cfg.validate()
tr = m2.make_trainer(cfg, scene, params)
B = args.seeds
keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(100, 100 + B))
run = jax.jit(jax.vmap(tr.run, in_axes=(0, 0, None)))
L = jax.vmap(lambda _: tr.init())(jnp.arange(B))
t0 = time.time()
succ = []
ev_ = []
for a in range(0, args.trials, 50):
    L, met = run(L, keys, jnp.arange(a, min(a + 50, args.trials)))
    succ.append(np.asarray(met.success))
    ev_.append(np.asarray(met.event))
succ = np.concatenate(succ, 1)
events = np.concatenate(ev_, 1)
tw = time.time() - t0
g = []
nst = []
to = []
for b in range(B):
    Lb = jax.tree.map(lambda x: x[b], L)
    ev = f13.evaluate_policy(scene, params, Lb, cfg, args.ev, 1)
    g.append(ev["success_rate"])
    nst.append(int(Lb.num_regions))
    to.append(ev["failures"]["timeout"] / args.ev)
tail = succ[:, -110:].mean(1)
print(
    f"{args.tag or ' '.join(flags)} | learn tail {tail.mean():.3f} {np.round(tail, 3)} | all {succ.mean():.3f} | greedy {np.mean(g):.3f} {np.round(g, 3)} "
    f"| timeout {np.mean(to):.2f} | states {nst} | ends tail goal/ball/robot/to "
    f"{[int((events[:, -110:] == e).sum()) for e in (1, 2, 3, 4)]} | {tw:.0f}s train {time.time() - t0:.0f}s",
    flush=True,
)
