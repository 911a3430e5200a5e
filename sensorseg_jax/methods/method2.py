"""Method 2: incremental segmentation with local linear models, and Q reuse.

The learner of the paper's "THE SECOND METHOD", one jittable function (PureJaxRL style):
`train = make_train(config, scene, params)`, then `train(key)` runs `config.num_trials`
trials; `jax.vmap(train)(keys)` runs many learners at once, and vmapping over a stacked
config sweeps its array fields. Per tick of a trial:
  1. x -> z = x / scene.feature_scale; the features of an object out of view become
     +-lost_value by the side it was lost to (zero-gradient models, paper Fig. 12);
  2. state = the region of the nearest representative (datum);
  3. an action lasts until the state changes (or `max_action_ticks`); then Eq. (1)
     Q-learning with reward `reward_step`, and a new action, 90 % greedy / 10 % random;
  4. actions (`action_set`): Q is [R, R + M + 1], R "go to state k", M repeated
     primitives, one "approach the goal view"; Eq. (3) picks the primitive of a
     model-driven action every tick, argmin_m |(s_d - z) - (A_m z + b_m)|^2, with s_d the
     goal view ("goal", default), another state's centroid ("targets"), or none ("primitives");
  5. the tick's datum (primitive, z, z' - z) goes through the merge rule (jumps, where an
     object appears or disappears, are not recorded).
A goal ends a trial with reward 1, a ball or robot out as a failure; a time-out only
truncates it. Each action's data are labelled "led to the goal" or not (policy B), the
models refitted and regions split (policies A and B, `local_models.segment`); Eqs. (4)/(5)
carry Q over to the new states. The open readings (reward, failure value, initial Q, gamma,
ties, action set, settle ticks, outcome label, camera) are `Method2Config` fields; what
each alternative measured is in docs/results.md ("Method 2's readings, measured").
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.learning.policy import Policy
from sensorseg_jax.methods import local_models as lm
from sensorseg_jax.params import ParamError
from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.scenes.base import GOAL, RUNNING, TIMEOUT, Scene, SceneState
from sensorseg_jax.sensing import memory as MEM
from sensorseg_jax.sensing.obs import Obs

ON_FULL = ("evict", "error")
ACTION_SETS = ("targets", "primitives", "goal")
REWARD_ON = ("action", "failure", "failure_timeout")
FAILURE_VALUES = ("forever", "once")
OUTCOME_LABELS = ("action", "trial", "value")
TIE_BREAKS = ("random", "first")
LOST_VECTORS = ("memory", "constants")
Q_INITS = ("zero", "otherwise")


class CapacityError(RuntimeError):
    """A fixed capacity (data or regions) was reached under `on_full="error"`."""


@pytree_dataclass
class Method2Config:
    """Hyper-parameters. Array fields can be swept with vmap; static ones fix shapes."""

    eps: float = 0.2  # merge radius, normalised units (a fifth of a feature range)
    beta: float = 0.2  # running-mean rate of the merge rule
    lost_value: float = 2.0  # |constant| given to the features of an object out of view
    # On a scene with memory (scenes.memory.with_memory; docs/readings.md, Memory): a lost object's
    # features are its memory ("memory") or the paper's +-lost_value ("constants"). Without
    # memory (lost_side) they are always the constants.
    lost_vectors: str = static("memory")
    split: lm.SplitRule = lm.SplitRule()
    alpha: float = 0.25  # Q-learning rate
    gamma: float = 0.9  # discount (docs/results.md: measured against 0.95 and 0.99)
    explore: float = 0.1  # random action 10 % of the time
    reward_goal: float = 1.0
    reward_step: float = -0.1  # the paper's "-0.1 otherwise"; where it is paid: `reward_on`
    reward_on: str = static("action")  # "action" | "failure" | "failure_timeout" (docs/results.md)
    failure_value: str = static("forever")  # "forever": -0.1 / (1 - gamma); "once": -0.1
    outcome_label: str = static(
        "action"
    )  # policy B's "result": "action" | "trial" | "value" (docs/results.md)
    max_action_ticks: int = 60  # an action that has not left its state by then ends (~2 s)
    tie_break: str = static("random")  # equal Q: "random" action, or the "first" in index order
    q_init: str = static("otherwise")  # Q before any update: -0.1 / (1 - gamma) ("otherwise"), or 0
    replan: bool = True  # Eq. (3) every tick; False: once per action, then repeated
    settle_ticks: int = 0  # a datum needs its primitive on this many ticks before as well
    data_capacity: int = static(6144)
    region_capacity: int = static(64)
    num_trials: int = static(1110)
    max_splits: int = static(16)  # split tries per end-of-trial segmentation
    kmeans_iters: int = static(8)
    num_neighbours: int = static(0)  # targets: the k states nearest to z (0: every state)
    action_set: str = static("goal")  # "goal" | "targets" | "primitives" (docs/results.md)
    on_full: str = static("evict")  # "evict": documented eviction rule; "error": CapacityError

    def smoke(self) -> "Method2Config":
        """The same config with the capacities of a smoke run (tests, `--smoke`): at most 512 data
        and 16 regions, 4 splits."""
        return self.replace(
            data_capacity=min(self.data_capacity, 512),
            region_capacity=min(self.region_capacity, 16),
            max_splits=4,
        )

    def validate(self) -> "Method2Config":
        if self.action_set not in ACTION_SETS:
            raise ParamError(f"action_set={self.action_set!r} must be one of {ACTION_SETS}")
        if self.reward_on not in REWARD_ON:
            raise ParamError(f"reward_on={self.reward_on!r} must be one of {REWARD_ON}")
        if self.failure_value not in FAILURE_VALUES:
            raise ParamError(
                f"failure_value={self.failure_value!r} must be one of {FAILURE_VALUES}"
            )
        if self.outcome_label not in OUTCOME_LABELS:
            raise ParamError(
                f"outcome_label={self.outcome_label!r} must be one of {OUTCOME_LABELS}"
            )
        if self.q_init not in Q_INITS:
            raise ParamError(f"q_init={self.q_init!r} must be one of {Q_INITS}")
        if self.lost_vectors not in LOST_VECTORS:
            raise ParamError(f"lost_vectors={self.lost_vectors!r} must be one of {LOST_VECTORS}")
        if self.tie_break not in TIE_BREAKS:
            raise ParamError(f"tie_break={self.tie_break!r} must be one of {TIE_BREAKS}")
        if self.on_full not in ON_FULL:
            raise ParamError(f"on_full={self.on_full!r} must be one of {ON_FULL}")
        if np.any(np.asarray(self.settle_ticks) < 0):
            raise ParamError(f"settle_ticks={self.settle_ticks} must be >= 0")
        for name in (
            "data_capacity",
            "region_capacity",
            "num_trials",
            "max_splits",
            "kmeans_iters",
        ):
            if int(getattr(self, name)) < 1:
                raise ParamError(f"{name}={getattr(self, name)} must be >= 1")
        for name, lo, hi in (
            ("beta", 0.0, 1.0),
            ("explore", 0.0, 1.0),
            ("gamma", 0.0, 1.0),
            ("alpha", 0.0, 1.0),
        ):
            v = np.asarray(getattr(self, name))
            if np.any(v < lo) or np.any(v > hi):
                raise ParamError(f"{name}={v} must be in [{lo}, {hi}]")
        if np.any(np.asarray(self.eps) <= 0):
            raise ParamError(f"eps={self.eps} must be > 0")
        return self


# --- sensing ---------------------------------------------------------------------------


def feature_objects(scene: Scene) -> np.ndarray:
    """Which object (index into Obs.visible) each feature belongs to."""
    return MEM.feature_objects(
        scene.num_objects, scene.obs_dim, getattr(scene, "feature_objects", None), scene.name
    )


def encode(obs: Obs, scale, objects, lost_value, lost_constants: bool = True):
    """Normalised sensor vector with the lost-object constants (module docstring, step 1);
    `lost_constants=False`: a lost object keeps its features (the memory's, on a memory scene)."""
    z = obs.x / scale
    if not lost_constants:
        return z.astype(jnp.float32)
    lost = ~obs.visible[objects]
    return jnp.where(lost, obs.side[objects] * lost_value, z).astype(jnp.float32)


def lost_constants(config: Method2Config, scene: Scene) -> bool:
    """Whether lost objects read as the paper's constants (`Method2Config.lost_vectors`)."""
    return config.lost_vectors == "constants" or scene.memory_kind == "lost_side"


def same_visibility(a: Obs, b: Obs):
    """No object appeared, disappeared or changed its lost side between a and b."""
    side_ok = jnp.where(a.visible, True, a.side == b.side)
    return jnp.all(a.visible == b.visible) & jnp.all(side_ok)


# --- actions ---------------------------------------------------------------------------
# Action layout of Q[R, R + M + 1]: R "go to state k" actions (Eq. (3) towards the centroid
# of state k), M repeated primitives, then one "approach the goal view" action (Eq. (3)
# towards the mean sensor vector seen just before the goals so far). `action_set` picks
# which are offered (module docstring, step 4; measured in docs/results.md).


def action_mask(
    action_set: str,
    targets,
    target_ok,
    r,
    z,
    observed,
    goal_seen,
    num_primitives: int,
    num_neighbours: int = 0,
):
    """Bool mask over the R + M + 1 actions at state r, sensor vector z."""
    R, M = target_ok.shape[0], num_primitives
    if action_set not in ACTION_SETS:
        raise ParamError(f"action_set={action_set!r} must be one of {ACTION_SETS}")
    tgt = target_ok & (jnp.arange(R) != r) & observed & (action_set == "targets")
    if 0 < num_neighbours < R:
        d2 = jnp.where(tgt, lm.sq_dists(targets, z), jnp.inf)
        kth = -jax.lax.top_k(-d2, num_neighbours)[0][-1]
        tgt = tgt & (d2 <= kth)
    prims = ~jnp.any(tgt) if action_set == "targets" else jnp.bool_(True)
    goal = observed & goal_seen & (action_set == "goal")
    return jnp.concatenate([tgt, jnp.full(M, prims), jnp.reshape(goal, (1,))])


def desired_primitive(models: lm.LocalModels, r, z, s_d):
    """Eq. (3): the primitive whose predicted gradient is closest to sdot_d = s_d - z."""
    want = s_d - z
    pred = models.predict(r, z)
    return jnp.argmin(jnp.sum((want - pred) ** 2, -1)).astype(jnp.int32)


def primitive_for(action, r, z, models, targets, goal_view):
    """The primitive an action takes at z: Eq. (3) for the target and goal-view actions."""
    R, M = targets.shape[0], models.b.shape[1]
    s_d = jnp.where(action < R, targets[jnp.minimum(action, R - 1)], goal_view)
    is_prim = (action >= R) & (action < R + M)
    return jnp.where(is_prim, action - R, desired_primitive(models, r, z, s_d)).astype(jnp.int32)


def masked_max(q, mask):
    return jnp.max(jnp.where(mask, q, -jnp.inf))


def greedy(q, mask, key=None):
    """Masked argmax; with a key, ties are broken at random."""
    noise = 0.0 if key is None else 1e-6 * jax.random.uniform(key, q.shape)
    return jnp.argmax(jnp.where(mask, q + noise, -jnp.inf)).astype(jnp.int32)


def epsilon_greedy(q, mask, key, explore, tie_break: str = "random"):
    k_coin, k_rand, k_tie = jax.random.split(key, 3)
    rand = jnp.argmax(jnp.where(mask, jax.random.uniform(k_rand, q.shape), -1.0)).astype(jnp.int32)
    best = greedy(q, mask, k_tie if tie_break == "random" else None)
    return jnp.where(jax.random.uniform(k_coin) < explore, rand, best)


# --- Q reuse, Eqs. (4) and (5) ------------------------------------------------------------


def transition_matrix(old_region, new_region, valid, num_regions: int):
    """T[j, i]: number of representatives classified into new state i from old state j."""
    return (
        jnp.zeros((num_regions, num_regions))
        .at[old_region, new_region]
        .add(valid.astype(jnp.float32))
    )


def reuse_weights(T):
    """Eq. (5): omega[j, i] = t(j, i) / sum_l t(l, i) (0 for a new state with no data)."""
    col = jnp.sum(T, axis=0, keepdims=True)
    return jnp.where(col > 0, T / jnp.where(col > 0, col, 1.0), 0.0)


def reuse_q(Q, T, q0=0.0):
    """Eq. (4): Q_new(i, a) = sum_j omega_ji Q_old(j, a). Q is [R, R + ...]; its first R
    columns are "go to state k" actions and are mapped to the new states the same way.
    A new state with no representatives (nothing to reuse) starts at `q0`, the initial Q."""
    R = T.shape[0]
    W = reuse_weights(T)
    q = W.T @ Q
    q = jnp.concatenate([q[:, :R] @ W, q[:, R:]], axis=1)
    empty = jnp.sum(T, axis=0) == 0
    return jnp.where(empty[:, None], q0, q)


def region_targets(data: lm.DataSet, num_regions, region_capacity: int):
    """s_d of each state: the centroid of its observed data; usable when most of its data
    are observed."""
    R = region_capacity
    seg = jnp.where(data.valid, data.region, R)
    obs_w = (data.valid & data.observed).astype(jnp.float32)
    n_obs = jax.ops.segment_sum(obs_w, seg, R + 1)[:R]
    n_all = jax.ops.segment_sum(data.valid.astype(jnp.float32), seg, R + 1)[:R]
    sums = jax.ops.segment_sum(obs_w[:, None] * data.s, seg, R + 1)[:R]
    cent = sums / jnp.maximum(n_obs, 1.0)[:, None]
    ok = (jnp.arange(R) < num_regions) & (n_obs > 0) & (2 * n_obs >= n_all)
    return cent, ok


# --- the learner -------------------------------------------------------------------------


@pytree_dataclass
class Learner:
    data: lm.DataSet
    num_regions: jnp.ndarray  # i32
    models: lm.LocalModels
    targets: jnp.ndarray  # f32[R, d] s_d of each state
    target_ok: jnp.ndarray  # bool[R]
    goal_view: jnp.ndarray  # f32[d] mean observed sensor vector on the tick before a goal
    goal_count: jnp.ndarray  # f32 goals behind goal_view
    Q: jnp.ndarray  # f32[R, R + M + 1]
    action_id: jnp.ndarray  # i32 actions so far (tags data for policy B)
    refused_at: jnp.ndarray  # f32[R, M] see local_models.segment
    updates: jnp.ndarray  # f32[R, R + M + 1] Q updates per state-action (a split's halves share)


@pytree_dataclass
class TrialCarry:
    """The loop state of one learning trial (`make_trainer`), tick to tick."""

    scene_state: SceneState
    state: jnp.ndarray  # i32 the state the current action started in
    action: jnp.ndarray  # i32 the current action
    value: jnp.ndarray  # f32 max_a Q of that state when the action started (outcome "value")
    action_ticks: jnp.ndarray  # i32 ticks the current action has run
    first: jnp.ndarray  # bool the trial's first tick (no action to finish yet)
    primitive: jnp.ndarray  # i32 the primitive sent last tick
    run_length: jnp.ndarray  # i32 ticks in a row that primitive has been sent (settle_ticks)
    last_seen: jnp.ndarray  # f32[d] the last sensor vector with ball and goal in view
    learner: "Learner"
    key: jnp.ndarray
    num_updates: jnp.ndarray  # i32 Q updates this trial
    td_error: jnp.ndarray  # f32 sum of |TD error| over them


@pytree_dataclass
class TrialMetrics:
    success: jnp.ndarray
    ticks: jnp.ndarray
    event: jnp.ndarray
    num_states: jnp.ndarray  # regions after this trial's segmentation
    num_observed_states: jnp.ndarray  # of which ball and goal in view
    num_data: jnp.ndarray
    splits_a: jnp.ndarray
    splits_b: jnp.ndarray
    refused: jnp.ndarray
    capacity_hit: jnp.ndarray  # a split was wanted with the region capacity full
    data_overflow: jnp.ndarray  # cumulative observations under the eviction rule
    num_updates: jnp.ndarray  # Q updates (actions that ended) in this trial
    td_error: jnp.ndarray  # mean |TD error| of those updates (0 when none)


def num_actions(config: Method2Config, num_primitives: int) -> int:
    return config.region_capacity + num_primitives + 1


def initial_q(cfg: Method2Config):
    """Q of a state-action before any experience (`q_init`): 0, or "otherwise": the value of
    the paper's "-0.1 otherwise" for ever, -0.1 / (1 - gamma) (= a failure's "forever" value)."""
    return cfg.reward_step / (1.0 - cfg.gamma) if cfg.q_init == "otherwise" else 0.0


def init_learner(config: Method2Config, dim: int, num_primitives: int) -> Learner:
    R, M = config.region_capacity, num_primitives
    data = lm.empty_data(config.data_capacity, dim)
    return Learner(
        data=data,
        num_regions=jnp.int32(1),
        models=lm.fit_models(
            data, R, M, config.split.ridge, config.split.weight_cap, config.split.fit_observed
        ),
        targets=jnp.zeros((R, dim)),
        target_ok=jnp.zeros(R, bool),
        goal_view=jnp.zeros(dim),
        goal_count=jnp.float32(0.0),
        Q=jnp.full((R, num_actions(config, M)), initial_q(config), jnp.float32),
        action_id=jnp.int32(0),
        refused_at=jnp.zeros((R, M)),
        updates=jnp.zeros((R, num_actions(config, M))),
    )


def step_reward(cfg: Method2Config):
    """Reward of an action that did not end the trial: -0.1 under reward_on="action", else 0."""
    return cfg.reward_step if cfg.reward_on == "action" else 0.0


def failure_target(cfg: Method2Config):
    """Target of the action that ended a trial in a failure: -0.1 once, or -0.1 for ever."""
    if cfg.failure_value == "forever":
        return cfg.reward_step / (1.0 - cfg.gamma)
    return cfg.reward_step


def terminal_target(cfg: Method2Config, event, next_value):
    """Q target of the action during which the trial ended with `event` (module docstring):
    a goal 1; a time-out bootstraps on `next_value` (the trial is only truncated) unless
    reward_on="failure_timeout", which counts it as a failure; a ball or robot out is a failure."""
    timeout = event == TIMEOUT
    truncated = timeout & (cfg.reward_on != "failure_timeout")
    target = jnp.where(truncated, step_reward(cfg) + cfg.gamma * next_value, failure_target(cfg))
    return jnp.where(event == GOAL, cfg.reward_goal, target)


def _q_update(Q, r, a, target, alpha, when):
    new = (1 - alpha) * Q[r, a] + alpha * target
    return Q.at[r, a].set(jnp.where(when, new, Q[r, a]))


class Trainer(NamedTuple):
    """`init()` -> Learner; `run(learner, key, trials, cfg)` -> (Learner, TrialMetrics over the
    given trial indices); `train(key, cfg)` = run over all `num_trials` from `init()`.
    Trial t draws from `fold_in(key, t)`, so running in chunks gives the same learner."""

    init: Callable
    run: Callable
    train: Callable


def make_train(config: Method2Config, scene: Scene, params, params_after=None, change_trial=None):
    """`train(key, config=config) -> (Learner, TrialMetrics stacked over trials)`, jittable.
    `jax.vmap(train)(keys)` runs independent learners; vmap over a stacked config sweeps."""
    return make_trainer(config, scene, params, params_after, change_trial).train


def make_trainer(
    config: Method2Config, scene: Scene, params, params_after=None, change_trial=None
) -> Trainer:
    """The pieces of `make_train`, for running in chunks (progress bars, checkpoints).

    `params_after` / `change_trial`: the scene params switch to `params_after` from trial
    `change_trial` on (the environment change of Fig. 15).
    """
    config.validate()
    M, d = scene.num_primitives, scene.obs_dim
    R = config.region_capacity
    scale = jnp.asarray(scene.feature_scale)
    objects = jnp.asarray(feature_objects(scene))
    constants = lost_constants(config, scene)
    if (params_after is None) != (change_trial is None):
        raise ParamError("give both params_after and change_trial, or neither")

    def params_at(trial):
        if params_after is None:
            return params
        return jax.tree.map(
            lambda a, b: jnp.where(trial >= change_trial, b, a), params, params_after
        )

    def mask_at(L, r, z, obs):
        return action_mask(
            config.action_set,
            L.targets,
            L.target_ok,
            r,
            z,
            obs.observed,
            L.goal_count > 0,
            M,
            config.num_neighbours,
        )

    def run_trial(cfg, L: Learner, key, p):
        enc = lambda o: encode(o, scale, objects, cfg.lost_value, constants)  # noqa: E731
        k_reset, k_loop = jax.random.split(key)
        first_id = L.action_id  # the trial's first action (policy B with outcome_label="trial")

        def body(c: TrialCarry) -> TrialCarry:
            st, L = c.scene_state, c.learner
            k, k_act = jax.random.split(c.key)
            z = enc(st.obs)
            last_seen = jnp.where(st.obs.observed, z, c.last_seen)
            d2 = lm.sq_dists(L.data.s, z)  # shared by the classification and the merge rule
            r = lm.classify(L.data, z, d2)
            changed = c.first | (r != c.state) | (c.action_ticks >= cfg.max_action_ticks)
            mask = mask_at(L, r, z, st.obs)
            finish = changed & ~c.first
            v_next = masked_max(L.Q[r], mask)
            target = step_reward(cfg) + cfg.gamma * v_next
            Q = _q_update(L.Q, c.state, c.action, target, cfg.alpha, finish)
            td = jnp.where(finish, jnp.abs(target - L.Q[c.state, c.action]), 0.0)
            # Policy B's label of the action that just ended (outcome_label): "action" and "value"
            # label every action, "trial" only the whole trial at its end.
            per_action = cfg.outcome_label != "trial"
            desirable = (
                (v_next > c.value).astype(jnp.float32) if cfg.outcome_label == "value" else 0.0
            )
            data = lm.label_outcome(L.data, L.action_id, desirable, finish & per_action)
            act_id = L.action_id + finish
            a_new = epsilon_greedy(Q[r], mask, k_act, cfg.explore, config.tie_break)
            cur_a = jnp.where(changed, a_new, c.action)
            cur_r = jnp.where(changed, r, c.state)
            cur_v = jnp.where(changed, masked_max(Q[r], mask), c.value)
            prim = jnp.where(
                changed | cfg.replan,
                primitive_for(cur_a, r, z, L.models, L.targets, L.goal_view),
                c.primitive,
            )
            nst = scene.step(st, prim, p)
            z2 = enc(nst.obs)
            # Ticks in a row this primitive has been applied. z2 - z shows the motion of earlier
            # ticks (image delay, motor lag), so a datum is recorded only once that motion was
            # this primitive's too (`settle_ticks`).
            run_len = jnp.where(c.first | (prim != c.primitive), 1, c.run_length + 1)
            keep = (
                same_visibility(st.obs, nst.obs)
                & (nst.event == RUNNING)
                & (run_len > cfg.settle_ticks)
            )
            data, _ = lm.add_datum(
                data, z, z2 - z, prim, r, st.obs.observed, act_id, cfg.eps, cfg.beta, keep, d2
            )
            # The trial ended during this tick: the last action's terminal update.
            done = nst.event != RUNNING
            goal = nst.event == GOAL

            def terminal(Q):
                r2 = lm.classify(data, z2)
                mask2 = mask_at(L, r2, z2, nst.obs)
                target = terminal_target(cfg, nst.event, masked_max(Q[r2], mask2))
                return _q_update(Q, cur_r, cur_a, target, cfg.alpha, True), jnp.abs(
                    target - Q[cur_r, cur_a]
                )

            Q, end_td = jax.lax.cond(done, terminal, lambda Q: (Q, jnp.float32(0.0)), Q)
            td = td + end_td
            updates = L.updates.at[c.state, c.action].add(finish).at[cur_r, cur_a].add(done)
            data = lm.label_outcome(data, act_id, goal, done, None if per_action else first_id)
            # The goal view: running mean of the last observed vector before each goal.
            n_g = L.goal_count + goal
            gv = jnp.where(
                goal, L.goal_view + (last_seen - L.goal_view) / jnp.maximum(n_g, 1.0), L.goal_view
            )
            L = L.replace(
                data=data,
                Q=Q,
                action_id=act_id + done,
                goal_view=gv,
                goal_count=n_g,
                updates=updates,
            )
            return TrialCarry(
                scene_state=nst,
                state=cur_r,
                action=cur_a,
                value=cur_v,
                action_ticks=jnp.where(changed, 1, c.action_ticks + 1),
                first=jnp.bool_(False),
                primitive=prim,
                run_length=run_len,
                last_seen=last_seen,
                learner=L,
                key=k,
                num_updates=c.num_updates + finish + done,
                td_error=c.td_error + td,
            )

        init = TrialCarry(
            scene_state=scene.reset(k_reset, p),
            state=jnp.int32(0),
            action=jnp.int32(0),
            value=jnp.float32(0.0),
            action_ticks=jnp.int32(0),
            first=jnp.bool_(True),
            primitive=jnp.int32(0),
            run_length=jnp.int32(0),
            last_seen=jnp.zeros(d),
            learner=L,
            key=k_loop,
            num_updates=jnp.int32(0),
            td_error=jnp.float32(0.0),
        )
        return jax.lax.while_loop(lambda c: c.scene_state.event == RUNNING, body, init)

    def end_of_trial(cfg, L: Learner):
        old = L.data.region
        data, nr, models, refused, stats = lm.segment(
            L.data,
            L.num_regions,
            cfg.split,
            R,
            M,
            config.max_splits,
            config.kmeans_iters,
            L.refused_at,
        )
        T = transition_matrix(old, data.region, data.valid, R)
        split = nr > L.num_regions
        Q = jnp.where(split, reuse_q(L.Q, T, initial_q(cfg)), L.Q)
        updates = jnp.where(split, reuse_q(L.updates, T), L.updates)
        targets, ok = region_targets(data, nr, R)
        return L.replace(
            data=data,
            num_regions=nr,
            models=models,
            targets=targets,
            target_ok=ok,
            Q=Q,
            refused_at=refused,
            updates=updates,
        ), stats

    def init():
        return init_learner(config, d, M)

    def run(L: Learner, key, trials, cfg: Method2Config = config):
        def one(L, trial):
            end = run_trial(cfg, L, jax.random.fold_in(key, trial), params_at(trial))
            final, L = end.scene_state, end.learner
            L, stats = end_of_trial(cfg, L)
            metrics = TrialMetrics(
                success=final.event == GOAL,
                ticks=final.t,
                event=final.event,
                num_states=L.num_regions,
                num_observed_states=jnp.sum(L.target_ok).astype(jnp.int32),
                num_data=L.data.size,
                splits_a=stats.splits_a,
                splits_b=stats.splits_b,
                refused=stats.refused,
                capacity_hit=stats.capacity_hit,
                data_overflow=L.data.overflow,
                num_updates=end.num_updates,
                td_error=end.td_error / jnp.maximum(end.num_updates, 1),
            )
            return L, metrics

        return jax.lax.scan(one, L, jnp.asarray(trials, jnp.int32))

    def train(key, cfg: Method2Config = config):
        return run(init(), key, jnp.arange(config.num_trials), cfg)

    return Trainer(init=init, run=run, train=train)


def check_capacity(config: Method2Config, metrics: TrialMetrics) -> dict:
    """Host-side capacity report; raises CapacityError under `on_full="error"`."""
    overflow = int(np.max(np.asarray(metrics.data_overflow)))
    region_hit = bool(np.any(np.asarray(metrics.capacity_hit)))
    report = {
        "data_overflow": overflow,
        "region_capacity_hit": region_hit,
        "data_capacity": config.data_capacity,
        "region_capacity": config.region_capacity,
    }
    if config.on_full == "error" and (overflow or region_hit):
        what = (
            f"data_capacity={config.data_capacity} was full for {overflow} observations"
            if overflow
            else f"region_capacity={config.region_capacity} stopped wanted splits"
        )
        raise CapacityError(f"method 2: {what}; raise it, or use on_full='evict'")
    return report


# --- the final greedy policy, for the shared evaluation harness -----------------------------


@pytree_dataclass
class M2Carry:
    state: jnp.ndarray
    action: jnp.ndarray
    ticks: jnp.ndarray
    primitive: jnp.ndarray


@pytree_dataclass
class Method2Policy(Policy):
    """Greedy policy of a trained learner: same states, actions and Eq. (3) as in training
    (`explore` > 0: random actions that often, as while learning)."""

    data: lm.DataSet
    models: lm.LocalModels
    targets: jnp.ndarray
    target_ok: jnp.ndarray
    goal_view: jnp.ndarray
    goal_count: jnp.ndarray
    Q: jnp.ndarray
    scale: jnp.ndarray
    objects: jnp.ndarray
    lost_value: jnp.ndarray
    max_action_ticks: jnp.ndarray
    replan: jnp.ndarray
    explore: jnp.ndarray  # 0: the greedy policy; 0.1: the learner's own behaviour
    action_set: str = static("goal")
    num_neighbours: int = static(0)
    tie_break: str = static("random")
    lost_constants: bool = static(True)

    @classmethod
    def from_learner(
        cls, learner: Learner, scene: Scene, config: Method2Config, explore: float = 0.0
    ) -> "Method2Policy":
        return cls(
            data=learner.data,
            models=learner.models,
            targets=learner.targets,
            target_ok=learner.target_ok,
            goal_view=learner.goal_view,
            goal_count=learner.goal_count,
            Q=learner.Q,
            scale=jnp.asarray(scene.feature_scale),
            objects=jnp.asarray(feature_objects(scene)),
            lost_value=jnp.asarray(config.lost_value, jnp.float32),
            max_action_ticks=jnp.asarray(config.max_action_ticks, jnp.int32),
            replan=jnp.asarray(config.replan),
            explore=jnp.asarray(explore, jnp.float32),
            action_set=config.action_set,
            num_neighbours=config.num_neighbours,
            tie_break=config.tie_break,
            lost_constants=lost_constants(config, scene),
        )

    @property
    def num_primitives(self) -> int:
        return self.models.b.shape[1]

    def state_of(self, obs: Obs):
        z = encode(obs, self.scale, self.objects, self.lost_value, self.lost_constants)
        return lm.classify(self.data, z), z

    def init(self, obs):
        return M2Carry(
            state=jnp.int32(-1), action=jnp.int32(0), ticks=jnp.int32(0), primitive=jnp.int32(0)
        )

    def act(self, carry: M2Carry, obs, key):
        r, z = self.state_of(obs)
        changed = (r != carry.state) | (carry.ticks >= self.max_action_ticks)
        mask = action_mask(
            self.action_set,
            self.targets,
            self.target_ok,
            r,
            z,
            obs.observed,
            self.goal_count > 0,
            self.num_primitives,
            self.num_neighbours,
        )
        # Ties broken as the learner's own greedy choice does (epsilon_greedy, tie_break).
        tie_key = key if self.tie_break == "random" else None
        a = jnp.where(
            changed,
            jnp.where(
                self.explore > 0,
                epsilon_greedy(self.Q[r], mask, key, self.explore, self.tie_break),
                greedy(self.Q[r], mask, tie_key),
            ),
            carry.action,
        )
        prim = jnp.where(
            changed | self.replan,
            primitive_for(a, r, z, self.models, self.targets, self.goal_view),
            carry.primitive,
        )
        return prim, M2Carry(
            state=r, action=a, ticks=jnp.where(changed, 1, carry.ticks + 1), primitive=prim
        )


__all__ = [
    "Method2Config",
    "Learner",
    "TrialMetrics",
    "TrialCarry",
    "CapacityError",
    "ACTION_SETS",
    "make_train",
    "make_trainer",
    "Trainer",
    "init_learner",
    "num_actions",
    "check_capacity",
    "feature_objects",
    "encode",
    "lost_constants",
    "LOST_VECTORS",
    "same_visibility",
    "action_mask",
    "desired_primitive",
    "primitive_for",
    "transition_matrix",
    "reuse_weights",
    "reuse_q",
    "region_targets",
    "Method2Policy",
    "M2Carry",
]
