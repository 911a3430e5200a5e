"""Batched tabular Q-learning where one action = one primitive repeated until the state changes.

Thousands of envs step in parallel and update one shared Q-table (Eq. 1 of the
paper). The update is synchronous: in each tick, every (s, a) whose action ended
in some env moves once toward the mean of those envs' targets,
    Q(s, a) <- Q(s, a) + alpha * mean_i [r_i + gamma * max_a' Q(s'_i, a') - Q(s, a)],
which is Eq. 1 applied to the batch average (identical to it when one env ends
(s, a) in the tick). Envs that end a trial restart at once from a pool of fresh
random starts drawn every chunk. Every env ticks every tick, so the search time
is num_envs x ticks.

`make_chunk` gives a jitted `chunk(carry) -> carry` of `chunk_ticks` ticks; `train`
loops chunks with a progress bar and a stopping rule (see `QConfig`).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.params import ParamError, check_batch_size
from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.scenes.base import GOAL, RUNNING, TIMEOUT, Scene, SceneState, jit_over_params

KEEP_RULES = ("best", "last")


@pytree_dataclass
class QConfig:
    """Q-learning and its stopping rule.

    Training stops at `budget_ticks`, or earlier when the greedy policy's success on
    `val_trials` held-out starts (measured every `eval_every_ticks`) has not beaten
    its best by more than `tolerance` for `patience` measurements in a row.
    """

    alpha: float = 0.25
    gamma: float = 0.9
    epsilon: float = 0.1  # random primitive this often, else greedy
    max_action_ticks: int = 100  # an action that has not changed the state ends here
    num_envs: int = static(16384)
    chunk_ticks: int = static(250)
    pool_size: int = static(16384)  # fresh starts drawn per chunk
    budget_ticks: int = static(500_000_000)
    eval_every_ticks: int = static(25_000_000)
    val_trials: int = static(1000)
    patience: int = static(3)
    tolerance: float = static(0.01)
    # Learning from easy missions (Asada et al. 1995a), off when easy_ticks = 0: trials
    # start from the easiest `easy_start` share of each pool of starts (by the caller's
    # `easiness(obs)`), widening linearly to all starts over the first easy_ticks ticks.
    easy_ticks: int = static(0)
    easy_start: float = static(0.1)
    # Which table training returns (open reading "what the baseline keeps", docs/readings.md):
    # "best" = the one with the best validation success so far, "last" = the final one.
    keep: str = static("best")

    def validate(self) -> "QConfig":
        for name in (
            "num_envs",
            "chunk_ticks",
            "pool_size",
            "budget_ticks",
            "eval_every_ticks",
            "val_trials",
            "patience",
        ):
            check_batch_size(name, getattr(self, name))
        if self.keep not in KEEP_RULES:
            raise ParamError(f"keep={self.keep!r} must be one of {KEEP_RULES}")
        for name, lo, hi in (("alpha", 0, 1), ("gamma", 0, 1), ("epsilon", 0, 1)):
            v = getattr(self, name)
            if isinstance(v, float) and not lo <= v <= hi:
                raise ParamError(f"{name}={v} must be in [{lo}, {hi}]")
        return self


@pytree_dataclass
class QCarry:
    states: SceneState  # [B] current scene states
    state: jnp.ndarray  # i32[B] state the current action started in
    primitive: jnp.ndarray  # i32[B] primitive being repeated
    held: jnp.ndarray  # i32[B] ticks it has been held
    q: jnp.ndarray  # f32[S, A]
    key: jnp.ndarray
    transitions: jnp.ndarray  # i32 actions completed (for the log)
    goals: jnp.ndarray  # i32 goals scored while learning
    restart: (
        jnp.ndarray
    )  # i32[B] pool index an env that ended its trial in the last tick restarts from


def q_update(q, s, a, r, s_next, terminal, mask, alpha, gamma):
    """Synchronous batched Eq. 1 (mean TD error per (s, a) over the masked transitions)."""
    num_s, num_a = q.shape
    target = r + gamma * jnp.where(terminal, 0.0, jnp.max(q[s_next], axis=-1))
    idx = s * num_a + a
    td = jnp.where(mask, target - q[s, a], 0.0)
    total = jax.ops.segment_sum(td, idx, num_s * num_a)
    count = jax.ops.segment_sum(mask.astype(q.dtype), idx, num_s * num_a)
    return q + alpha * (total / jnp.maximum(count, 1.0)).reshape(num_s, num_a)


def epsilon_greedy(key, q, s, epsilon):
    k_explore, k_prim = jax.random.split(key)
    random = jax.random.randint(k_prim, s.shape, 0, q.shape[1])
    explore = jax.random.uniform(k_explore, s.shape) < epsilon
    return jnp.where(explore, random, jnp.argmax(q[s], axis=-1)).astype(jnp.int32)


def make_chunk(
    scene: Scene,
    params,
    classify: Callable,
    num_states: int,
    config: QConfig,
    easiness: Callable | None = None,
):
    """Jittable `init(key) -> QCarry` and `chunk(carry, share) -> carry` (chunk_ticks ticks).

    `share` in (0, 1]: trials restart from the easiest `share` of the pool (needs `easiness`).
    """
    classify_batch = jax.vmap(classify)
    A = scene.num_primitives

    def init(key):
        k_pool, k_act, key = jax.random.split(key, 3)
        states = scene.reset_batch(k_pool, params, config.num_envs)
        q = jnp.zeros((num_states, A), jnp.float32)
        s = classify_batch(states.obs)
        prim = epsilon_greedy(k_act, q, s, config.epsilon)
        return QCarry(
            states=states,
            state=s,
            primitive=prim,
            held=jnp.zeros_like(s),
            q=q,
            key=key,
            transitions=jnp.int32(0),
            goals=jnp.int32(0),
            restart=jnp.zeros_like(s),
        )

    def restart(states: SceneState, pick, pool: SceneState) -> SceneState:
        """Envs whose trial has ended start afresh from pool[pick]."""
        done = states.event != RUNNING
        return jax.tree.map(
            lambda p, s: jnp.where(done.reshape(done.shape + (1,) * (s.ndim - 1)), p[pick], s),
            pool,
            states,
        )

    def tick(c: QCarry, pool: SceneState, pool_s, num_easy, key):
        # The restarts drawn in the last tick happen here, on the carried (stored) states: XLA
        # on CPU would otherwise fuse the whole step into each leaf's select and recompute it
        # there (3x slower per tick); the values are the same either way.
        k_pick, k_act = jax.random.split(key)
        states = scene.step_batch(restart(c.states, c.restart, pool), c.primitive, params)
        held = c.held + 1
        s_next = classify_batch(states.obs)
        done = states.event != RUNNING
        ended = done | (s_next != c.state) | (held >= config.max_action_ticks)
        reward = (states.event == GOAL).astype(jnp.float32)
        terminal = done & (states.event != TIMEOUT)  # a time-out is a cut, not an end: bootstrap
        q = q_update(
            c.q, c.state, c.primitive, reward, s_next, terminal, ended, config.alpha, config.gamma
        )
        # Finished trials restart from the pool of fresh starts (at the next tick's start).
        pick = jax.random.randint(k_pick, done.shape, 0, num_easy)
        s_now = jnp.where(done, pool_s[pick], s_next)
        new_prim = epsilon_greedy(k_act, q, s_now, config.epsilon)
        return QCarry(
            states=states,
            state=jnp.where(ended, s_now, c.state),
            primitive=jnp.where(ended, new_prim, c.primitive),
            held=jnp.where(ended, 0, held),
            q=q,
            key=c.key,
            transitions=c.transitions + jnp.sum(ended).astype(jnp.int32),
            goals=c.goals + jnp.sum(reward > 0).astype(jnp.int32),
            restart=pick,
        )

    def chunk(c: QCarry, share=1.0) -> QCarry:
        key, k_pool, k_ticks = jax.random.split(c.key, 3)
        pool = scene.reset_batch(k_pool, params, config.pool_size)
        if easiness is not None:  # easiest first, so the first num_easy are the easy missions
            order = jnp.argsort(-jax.vmap(easiness)(pool.obs))
            pool = jax.tree.map(lambda a: a[order], pool)
        num_easy = jnp.clip(jnp.ceil(share * config.pool_size), 1, config.pool_size).astype(
            jnp.int32
        )
        pool_s = classify_batch(pool.obs)
        c, _ = jax.lax.scan(
            lambda cc, k: (tick(cc, pool, pool_s, num_easy, k), None),
            c,
            jax.random.split(k_ticks, config.chunk_ticks),
        )
        return c.replace(key=key, states=restart(c.states, c.restart, pool))  # this chunk's pool

    return init, chunk


def train(
    scene: Scene,
    params,
    classify: Callable,
    num_states: int,
    make_policy: Callable,
    config: QConfig,
    key,
    validate: Callable,
    progress: bool = True,
    easiness: Callable | None = None,
):
    """Run chunks until the budget or the stopping rule. Returns (q, log dict).

    `make_policy(q)` builds the greedy policy; `validate(policy) -> success rate` measures
    it on held-out starts; `easiness(obs)` ranks starts for learning from easy missions.
    The stopping rule only counts checks made once every start is in play.
    """
    config.validate()
    if config.easy_ticks and easiness is None:
        raise ParamError(f"easy_ticks={config.easy_ticks} needs an easiness(obs) function")
    from tqdm.auto import tqdm

    easy = easiness if config.easy_ticks else None
    made = lambda p: make_chunk(scene, p, classify, num_states, config, easy)  # noqa: E731
    carry = jit_over_params(scene, params, lambda p, k: made(p)[0](k), "q_init")(key)
    chunk = jit_over_params(scene, params, lambda p, c, share: made(p)[1](c, share), "q_chunk")
    ticks_per_chunk = config.num_envs * config.chunk_ticks
    chunks_per_eval = max(1, config.eval_every_ticks // ticks_per_chunk)
    max_chunks = max(1, config.budget_ticks // ticks_per_chunk)
    curve, best, stale, ticks = [], -1.0, 0, 0
    kept = {"q": None, "val_success_rate": -1.0, "ticks": 0}
    bar = tqdm(
        total=max_chunks * ticks_per_chunk,
        desc="Q-learning (hand-designed grid)",
        unit="tick",
        unit_scale=True,
        disable=not progress,
        leave=False,
    )
    for i in range(1, max_chunks + 1):
        share = (
            min(1.0, config.easy_start + (1 - config.easy_start) * ticks / config.easy_ticks)
            if config.easy_ticks
            else 1.0
        )
        carry = chunk(carry, share)
        ticks += ticks_per_chunk
        bar.update(ticks_per_chunk)
        if i % chunks_per_eval == 0 or i == max_chunks:
            rate = float(validate(make_policy(carry.q)))
            curve.append({"ticks": ticks, "val_success_rate": rate})
            bar.set_postfix(val_success=f"{rate:.3f}")
            if rate > kept["val_success_rate"]:
                kept = {"q": carry.q, "val_success_rate": rate, "ticks": ticks}
            if ticks < config.easy_ticks:
                continue  # still on easy missions: no verdict yet
            if rate > best + config.tolerance:
                best, stale = rate, 0
            else:
                stale += 1
                if stale >= config.patience:
                    break
    bar.close()
    stopped = "budget" if ticks >= max_chunks * ticks_per_chunk else "no_improvement"
    q = carry.q if config.keep == "last" or kept["q"] is None else kept["q"]
    log = {
        "search_ticks": ticks,
        "learning_curve": curve,
        "stopped_by": stopped,
        "kept": config.keep,
        "kept_at_ticks": ticks if config.keep == "last" else kept["ticks"],
        "kept_val_success_rate": curve[-1]["val_success_rate"]
        if config.keep == "last"
        else kept["val_success_rate"],
        "actions_completed": int(carry.transitions),
        "states_visited": int(np.sum(np.any(np.asarray(carry.q) != 0, 1))),
    }
    return q, log
