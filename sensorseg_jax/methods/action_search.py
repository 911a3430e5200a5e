"""Choose each state's primitive by trial: coordinate ascent over a policy's action table.

A state space built by method 1 comes with a map (each ellipsoid's own primitive, each
lost code's most successful one). Here the map is searched instead, keeping the states
and the policy's own decision rule: for one state at a time, every primitive is tried in
that state on the same `trials` fresh starts (all candidates in one batched, jitted run),
and the state keeps the primitive that scored the most goals (its current one on a tie).
Sweeps repeat this over every state. The search is robot time: every tick of every
candidate trial counts (`ticks`). A memoryless map over aliased states is a POMDP policy,
for which a value learner can oscillate (docs/results.md); scoring whole trials cannot.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.params import ParamError, check_batch_size
from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.scenes.base import GOAL, Scene, jit_over_params


@pytree_dataclass
class SearchConfig:
    """How a map is searched: `sweeps` passes over the states, each candidate primitive
    scored on the same `trials` fresh starts (drawn from the row's own key, never the
    evaluation starts)."""

    trials: int = static(320)
    sweeps: int = static(1)

    def validate(self) -> "SearchConfig":
        check_batch_size("trials", self.trials)
        if self.sweeps < 1:
            raise ParamError(f"sweeps={self.sweeps} must be >= 1")
        return self


def _candidates_fn(
    scene: Scene, params, set_action: Callable, num_primitives: int, shrink: bool = True
):
    """(starts, policy, state) -> (goals i32[A], ticks i32[A]) of `policy` with `state` set to each a.

    The A candidates run as one flat batch of A copies of the starts, a policy per trial
    (`ev.policies_side_by_side`; each copy draws the keys its starts draw alone): the same
    trials as a `vmap` over the candidates. With `shrink`, the trials still running are
    gathered into a half, a quarter and an eighth of the batch as the others end, so a
    candidate no longer waits for its longest trial. One CPU core, proposed's states
    (`python -m benchmarks.action_search`): the flat batch 2.8x, shrinking 8.7x the vmap."""
    run = ev._run_trials_fn(scene, False)

    def score(p, starts, policy, state):
        n = starts.t.shape[0]
        candidates = [set_action(policy, state, jnp.int32(a)) for a in range(num_primitives)]
        policies, axes = ev.policies_side_by_side(candidates, n)
        copies = jax.tree.map(lambda x: jnp.concatenate([x] * num_primitives), starts)
        total = n * num_primitives  # a trial's end frees its ticks: the batch halves as trials end
        sizes = ev.shrink_sizes(total, (1, 2, 3) if shrink else ())
        final = run(p, copies, policies, jax.random.PRNGKey(0), axes, n, sizes)
        per_candidate = lambda a: a.reshape(num_primitives, n)  # noqa: E731
        return (
            jnp.sum(per_candidate(final.event == GOAL), axis=1),
            jnp.sum(per_candidate(final.t), axis=1),
        )

    return jit_over_params(scene, params, score, "action_scores")


def search_actions(
    scene: Scene,
    params,
    policy,
    set_action: Callable,
    get_action: Callable,
    states,
    starts,
    config: SearchConfig = SearchConfig(),
    progress: bool = True,
):
    """Coordinate ascent over `states` (ints, in this order) on `starts`; returns (policy, log).

    `set_action(policy, state, a)` gives the policy with state's primitive set to a (jittable,
    state and a traced); `get_action(policy, state)` reads it. The log holds the search ticks,
    the goals of the current map before each state was tried, and every change made."""
    from tqdm.auto import tqdm

    trials, sweeps = starts.t.shape[0], config.validate().sweeps
    score = _candidates_fn(scene, params, set_action, scene.num_primitives)
    ticks, changes, curve = 0, [], []
    bar = tqdm(
        total=sweeps * len(states),
        desc="method 1: actions by trial",
        unit="state",
        disable=not progress,
        leave=False,
    )
    for sweep in range(sweeps):
        for s in states:
            goals, used = (np.asarray(a) for a in score(starts, policy, jnp.int32(s)))
            ticks += int(used.sum())
            current = int(get_action(policy, s))
            best = int(np.argmax(goals))
            curve.append(int(goals[current]))
            if goals[best] > goals[current]:
                policy = set_action(policy, jnp.int32(s), jnp.int32(best))
                changes.append(
                    {
                        "sweep": sweep,
                        "state": int(s),
                        "from": current,
                        "to": best,
                        "goals": [int(goals[current]), int(goals[best])],
                    }
                )
            bar.update(1)
            bar.set_postfix(goals=int(goals.max()), of=trials)
    bar.close()
    return policy, {
        "search_ticks": ticks,
        "trials": trials,
        "sweeps": sweeps,
        "changes": changes,
        "goals_before_each_state": curve,
    }


def search_method1_actions(
    scene: Scene, params, policy, key, config: SearchConfig = SearchConfig(), progress: bool = True
):
    """A method 1 policy's map searched on `config.trials` fresh starts drawn from `key`, the
    most visited states first (visits counted by running the built map on those starts, and
    those ticks counted too). Returns (policy, log)."""
    from sensorseg_jax.methods.method1_diagnosis import execution_stats

    trials = config.validate().trials
    # one jitted draw, as every other start: run eagerly it compiled ~120 tiny programs a row
    starts = jit_over_params(
        scene, params, lambda p, k: scene.reset_batch(k, p, trials), "search_starts"
    )(key)
    visits = execution_stats(scene, params, starts, policy)
    order = sorted(policy.decision_states(), key=lambda j: -int(visits["decisions"][j]))
    found, log = search_actions(
        scene,
        params,
        policy,
        lambda p, s, a: p.with_action(s, a),
        lambda p, s: p.action_of(s),
        order,
        starts,
        config,
        progress,
    )
    return found, {
        **log,
        "search_ticks": log["search_ticks"] + visits["ticks"],
        "order": order,
        "visits": [int(visits["decisions"][j]) for j in order],
    }
