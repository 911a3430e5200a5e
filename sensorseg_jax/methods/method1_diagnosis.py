"""Why a method 1 policy fails: per state, where its actions end and how far they run.

Three measures, all jitted and batched over trials (issue 22's diagnosis):
- `execution_stats`: run the policy from the given starts; per decision state (a slot for
  an observed decision, K + lost code otherwise) the decisions taken, the ticks each
  action was held, and the trials that ended (goal / ball out / robot out / time-out)
  while that state's action was held.
- `over_coverage`: from fresh observed starts, the share of each state's vectors from which
  repeating its primitive does not reach its promise (a state of a lower stage, or the
  goal, within the construction interval): the paper's "incorrect merging".
- `build_run_ticks` (in `method1.summary` as `slot_run_ticks`): the longest run among the
  successes that built each state, against which the execution holds are read.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.rollouts import repeat_primitive
from sensorseg_jax.scenes.base import EVENT_NAMES, RUNNING, Scene, SceneState
from sensorseg_jax.sensing.obs import Obs, num_lost_codes

EVENTS = EVENT_NAMES[1:]  # goal, ball_out, robot_out, timeout


def _stats_fn(scene: Scene, params, num_states: int):
    def run(starts: SceneState, policy, key):
        n = starts.t.shape[0]
        carry0 = jax.vmap(policy.init)(starts.obs)
        zeros = jnp.zeros(num_states, jnp.int32)
        acc0 = dict(
            decisions=zeros,
            held_sum=zeros,
            held_max=zeros,
            ended=jnp.zeros((num_states, 4), jnp.int32),
        )
        c0 = (starts, carry0, jnp.zeros(n, jnp.int32), jnp.zeros(n, jnp.int32), key, acc0)

        def per_state(values, idx, op=jax.ops.segment_sum):
            """`op` of `values` per state index (num_states: none, dropped)."""
            return op(values, idx, num_states + 1)[:num_states]

        def body(c):
            s, pc, owner, held, k, acc = c
            k, sub = jax.random.split(k)
            running = s.event == RUNNING
            prims, pc = jax.vmap(policy.act)(pc, s.obs, jax.random.split(sub, n))
            decided = running & (pc.ticks == 1)
            state = jax.vmap(policy.state_of)(s.obs)  # the state a decision now is taken in
            idx = jnp.where(decided & (held > 0), owner, num_states)  # the hold that just ended
            acc = dict(
                decisions=acc["decisions"]
                + per_state(decided.astype(jnp.int32), jnp.where(decided, state, num_states)),
                held_sum=acc["held_sum"] + per_state(held, idx),
                held_max=jnp.maximum(acc["held_max"], per_state(held, idx, jax.ops.segment_max)),
                ended=acc["ended"],
            )
            owner = jnp.where(decided, state, owner)
            held = jnp.where(decided, 1, held + running.astype(jnp.int32))
            nxt = jax.vmap(lambda st, a: scene.step(st, a, params))(s, prims)
            ends = running & (nxt.event != RUNNING)
            ev_idx = jnp.where(ends, owner * 4 + nxt.event - 1, num_states * 4)
            acc["ended"] = acc["ended"] + jax.ops.segment_sum(
                ends.astype(jnp.int32), ev_idx, num_states * 4 + 1
            )[:-1].reshape(num_states, 4)
            return nxt, pc, owner, held, k, acc

        out = jax.lax.while_loop(lambda c: jnp.any(c[0].event == RUNNING), body, c0)
        return {**out[-1], "ticks": jnp.sum(out[0].t)}

    return run


def execution_stats(scene: Scene, params, starts: SceneState, policy, seed: int = 0) -> dict:
    """Per decision state: decisions, mean / max ticks held, and how trials ended under it;
    `ticks`: the ticks the trials took."""
    num_states = policy.num_states
    acc = jax.jit(_stats_fn(scene, params, num_states))(starts, policy, jax.random.PRNGKey(seed))
    acc = jax.tree.map(np.asarray, acc)
    return {
        "decisions": acc["decisions"],
        "held_mean": acc["held_sum"] / np.maximum(acc["decisions"], 1),
        "held_max": acc["held_max"],
        "ended": {e: acc["ended"][:, i] for i, e in enumerate(EVENTS)},
        "ticks": int(acc["ticks"]),
    }


def _promise_kept(ells: E.Ellipsoids):
    def stop(obs: Obs, stage):
        slot, inside = E.classify(ells, obs.x)
        return obs.observed & inside & (ells.rank[slot] < stage)

    return stop


def over_coverage(scene: Scene, params, policy, key, num_starts: int, action_ticks: int) -> dict:
    """Per slot: observed fresh starts it owns, and the share from which its primitive breaks
    its promise (no lower stage and no goal within `action_ticks`)."""

    def run(key):
        starts = scene.reset_batch(key, params, num_starts)
        slot, inside = E.classify_batch(policy.ells, starts.obs.x)
        stage = policy.ells.rank[slot]
        prims = policy.actions[slot]
        stop = _promise_kept(policy.ells)
        res = jax.vmap(
            lambda s, a, k: repeat_primitive(scene, params, s, a, action_ticks, stop, k)
        )(starts, prims, stage)
        K = policy.ells.active.shape[0]
        owned = inside & starts.obs.observed
        idx = jnp.where(owned, slot, K)
        count = jax.ops.segment_sum(owned.astype(jnp.int32), idx, K + 1)[:K]
        kept = jax.ops.segment_sum((owned & res.success).astype(jnp.int32), idx, K + 1)[:K]
        return count, kept, jnp.sum(owned), jnp.sum(starts.obs.observed)

    count, kept, owned, observed = jax.tree.map(np.asarray, jax.jit(run)(key))
    return {
        "owned": count,
        "broken_share": np.where(count > 0, 1 - kept / np.maximum(count, 1), np.nan),
        "inside_share": float(owned) / max(int(observed), 1),
    }


def per_state_table(scene: Scene, policy, summary: dict, stats: dict, cover: dict) -> list[dict]:
    """One record per active slot and per lost code, for results.json."""
    K = policy.ells.active.shape[0]
    active = np.asarray(policy.ells.active)
    run_ticks = summary.get("slot_run_ticks")
    rows = []
    for j in list(np.flatnonzero(active)) + list(range(K, K + num_lost_codes(scene.num_objects))):
        lost = j >= K
        prim = (
            int(np.asarray(policy.lost_actions)[j - K])
            if lost
            else int(np.asarray(policy.actions)[j])
        )
        rows.append(
            {
                "state": f"lost_{j - K}" if lost else f"slot_{j}",
                "stage": None if lost else int(np.asarray(policy.ells.rank)[j]),
                "action": scene.primitive_names[prim],
                "decisions": int(stats["decisions"][j]),
                "held_mean": float(stats["held_mean"][j]),
                "held_max": int(stats["held_max"][j]),
                "built_run_max": None if lost or run_ticks is None else int(run_ticks[j]),
                **{f"ended_{e}": int(stats["ended"][e][j]) for e in EVENTS},
                "owned_starts": None if lost else int(cover["owned"][j]),
                "broken_share": None
                if lost or not np.isfinite(cover["broken_share"][j])
                else float(cover["broken_share"][j]),
            }
        )
    return rows
