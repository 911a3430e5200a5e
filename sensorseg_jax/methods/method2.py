"""Method 2: incremental segmentation with local linear models, and Q reuse.

The learner of the paper's "THE SECOND METHOD", one jittable function
(PureJaxRL style): `train = make_train(config, scene, params)`, then
`train(key)` runs `config.num_trials` trials; `jax.vmap(train)(keys)` runs many
independent learners at once (one learner is B = 1), and vmapping over a stacked
config sweeps its array fields.

Per tick of a trial:
  1. sensor vector -> normalised z = x / scene.feature_scale (the weighted norm's weights
     are the inverse feature ranges); the features of an object out of view are set to
     +lost_value (lost to the right) or -lost_value (lost to the left): large constants
     of opposite sign, so their local models have zero gradient (paper, Fig. 12).
  2. state = region of the nearest representative (datum).
  3. an action lasts until the state changes (or `max_action_ticks`, our guard against
     an action that never leaves its state). When it ends, Q-learning, Eq. (1), with
     reward `reward_step` (-0.1), and a new action, greedy 90 % / random 10 %.
  4. actions (`action_set`). Q is [R, R + M + 1]: R "go to state k" actions, M repeated
     primitives, one "approach the goal view" action. Eq. (3) picks the primitive of the
     model-driven actions every tick (`replan`), argmin_m |(s_d - z) - (A_m z + b_m)|^2 with
     the current region's models, until the state changes. The choice of s_d:
     - "goal" (default): s_d is the goal view, the running mean of the last observed sensor
       vector before each goal scored so far (ball large and centred, goal large). Where
       the models apply (ball and goal in view, a goal already seen) the approach action is
       offered next to the M repeated primitives; elsewhere only the repeated primitives.
     - "targets" (the most literal reading): where the models apply, the actions are "go to
       state k", s_d = the centroid of state k's observed data; repeated primitives only
       where the models cannot apply (an object out of view) or no other state exists.
     - "primitives": no Eq. (3) at all (ablation).
     "goal" departs from the paper in also offering repeated primitives where the models
     apply, because "targets" hardly learned: greedy success after 600 trials (500
     evaluation starts, single runs, seeds and gamma varied) was 0.2-1 % in 4 runs of
     "targets", 11-16 % in 2 of "primitives", 1-31 % in 9 of "goal". The greedy gradient
     rule stalls between states it cannot reach in a straight line.
  5. the tick's datum (primitive, z, z' - z) goes through the merge rule; a tick where an
     object appears or disappears is a jump, not a gradient, and is not recorded.
At the end of a trial: a goal gives reward 1 (terminal); a time-out bootstraps (it only
truncates the trial); a ball or robot out is a failure. The readings the paper leaves open
(its words: "We assign a reward value 1 when the ball was kicked into the goal or -0.1
otherwise"), each a field, settled by `experiments.method2_readings` (600 learning trials,
1000 greedy trials, seed 0, 65 deg camera; "L20": successes in the last 20 trials while
learning, mean over trials 491-600; results/method2_readings/results.json):
  - `reward_on` = "action" (default): -0.1 for every action that does not score; with
    `failure_value` = "forever" a failure is worth -0.1 / (1 - gamma) (-1 at gamma 0.9, -10 at
    0.99), the "-0.1 otherwise" of all the trials that would have followed. At gamma 0.99,
    zero init: L20 7.2 %, greedy 17.7 %. "failure" (-0.1 only at a ball or robot out, once):
    L20 10.3 %, greedy 4.5 % (4 seeds: 6.6 % / 3.5 %); "failure_timeout" (time-outs too):
    7.3 % / 0.0 %; "action" with a failure worth -0.1 once: 0 % / 0 %, every greedy trial
    drives the robot out of the field (leaving is the cheapest way to stop paying -0.1).
  - `q_init` = "otherwise" (default): Q of every state-action before any update, and of a
    state Eq. (4) has nothing to give (no representatives), is -0.1 / (1 - gamma), the value of
    "-0.1 otherwise" for ever; "zero": Q = 0. The paper gives no initial Q. Why it matters
    (diagnosis, results/method2_readings/multiseed.txt): with Q = 0 every value decays from
    0 towards about -0.1 / (1 - gamma), by alpha (1 - gamma) of the gap per update, a time
    constant of 400 updates per state-action at gamma 0.99. After 600 trials the values of a
    state still differ mostly by how often each action was tried (all near -5.7 in seed 0,
    within 0.2), so the greedy choice is the least-updated action, often the worst one
    (seed 0: "backward" with ball and goal in view, which drives the robot out), and the
    greedy policy changes from snapshot to snapshot: 2.0, 0.0, 17.2, 3.7, 3.5 % greedy
    success (400 trials each) after 150, 300, 600, 900, 1110 trials of one run. The 17.7 % of
    the first 600-trial probe was such a snapshot; the 1110-trial run scored 3.6 %. Starting
    at the fixed point of "-0.1 for ever", an untried action is not optimistic, failures and
    loops stay where they started, and only what led to a goal rises (the same dynamics as
    method 1's Q-learning with reward 1 for a goal and 0 otherwise, shifted).
  - `gamma` = 0.9 (default since the q_init diagnosis). Measured over 4 seeds (vmapped
    learners, 600 trials, L20 here = success over learning trials 491-600, greedy over 300
    starts per seed, `experiments.method2_multiseed`): zero init, gamma 0.99: L20 4.3 %,
    greedy 2.7 %; zero, 0.95: 9.5 % / 1.0 %; zero, 0.9: 8.4 % / 10.7 %; "otherwise", 0.99:
    8.0 % / 7.2 %; "otherwise", 0.9: 8.2 % / 12.0 % (per seed 0.3-27 %). A smaller gamma also
    makes a loop lose 10 % of its value per action instead of 1 %.
  - `tie_break` = "random" (greedy choice among equal Q at random; "first": the lowest index,
    i.e. "forward" first among untried primitives). Measured at gamma 0.99, zero init (single
    runs): "first" L20 4.5 %, greedy 0.1 %; "primitives" with "first" 13.9 % / 8.3 % (with
    "random" 2.4 % / 25.8 %). The greedy policy's own tie-break made no difference: the base
    probe repeated with random ties gave the same 17.7 % to the trial.
  - the split threshold `SplitRule.var_threshold` = 5e-3 (the paper: "a certain threshold"):
    the residual variances of the models (n >= 16) after 200 trials have median 2.1e-3, 90th
    percentile 3.0e-3. 1e-3 gives 31-43 states and no better learning (4 seeds, zero init,
    0.99: 7.3 % / 4.2 %; "otherwise", 0.9: 5.9 % / 5.0 %): finer memoryless states do not help.
  - `action_set` = "goal" (Eq. (3) with s_d = the goal view, next to the 8 repeated
    primitives): L20 7.2 %, greedy 17.7 %; "primitives" (the 8 primitives only): 2.4 % /
    25.8 % (4 seeds at gamma 0.9, zero init: 9.8 % / 4.9 %); "targets" (Eq. (3) towards
    another state's centroid): 0 % / 0 %. "goal" is kept: it is the only set that uses Eq. (3).
  - `max_action_ticks` = 60 (30: L20 7.3 %, greedy 0.1 %; 500, i.e. no cap: 15.2 % / 2.2 %).
  - `settle_ticks` = 0: every tick gives a datum (m, z, z' - z). The image delay (1 tick) and the
    motor lag (0.1 s, 3 ticks) make z' - z show the motion of earlier ticks, so just after a switch
    the gradient belongs to the previous primitive; with the default, the models' mean square
    residual is 40 % of the mean square gradient over the observed data (per model 20-70 %; seed 0,
    600 trials): the linear models explain little, and policy A's variance test mostly measures that. s > 0 records
    a datum only once its primitive has run s ticks before it (4 seeds, 600 trials, `--set
    settle_ticks=s`): s = 1: learning 8.4 %, greedy 0.1 %, 3-4 states; s = 4: 5.7 % / 3.4 %, 2-5
    states (the cleaner gradients fit one linear model, so policy A hardly splits); s = 4 with
    var_threshold 1e-3: 11.4 % / 6.8 %, 13-21 states; with 5e-4: 12.3 % / 3.8 %, 22-28 states.
    Against the default's 8.2 % / 12.0 % none is better beyond the seed-to-seed spread; kept at 0.
  - `outcome_label` = "action" (policy B's "desirable or undesirable result": did this action
    score); "value" (did it lead to a state of higher max Q): L20 7.1 %, greedy 12.7 %;
    "trial" (did its trial score; 4 seeds, 600 trials): learning 5.9 %, greedy 4.9 %, against
    8.2 % / 12.0 % for "action".
  - the camera (the experiments' --fov, scene param): 65 deg, the method 2 section's "narrow
    angle of view"; 36 deg (method 1's): L20 14.5 %, greedy 7.3 %, 43 states.
Single-run probes (seed 0, gamma 0.99, zero init unless said): differences of a few points,
and greedy differences of 10 or more, are within the run-to-run noise.

The data of each finished action are labelled "led to the goal" or "led elsewhere" (policy B); the
models are refitted and regions split (policies A and B, `local_models.segment`);
after a split the new Q is initialised from the old one by Eqs. (4)/(5) through the
matrix T of representatives moving from old to new states. The target-action axis
of Q is mapped with the same weights (our extension: those actions name states too).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from sensorseg_jax.learning.policy import Policy
from sensorseg_jax.methods import local_models as lm
from sensorseg_jax.params import ParamError
from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.scenes.base import GOAL, RUNNING, TIMEOUT, Scene
from sensorseg_jax.sensing.obs import Obs

ON_FULL = ("evict", "error")
ACTION_SETS = ("targets", "primitives", "goal")
REWARD_ON = ("action", "failure", "failure_timeout")
FAILURE_VALUES = ("forever", "once")
OUTCOME_LABELS = ("action", "trial", "value")
TIE_BREAKS = ("random", "first")
Q_INITS = ("zero", "otherwise")


class CapacityError(RuntimeError):
    """A fixed capacity (data or regions) was reached under `on_full="error"`."""


@pytree_dataclass
class Method2Config:
    """Hyper-parameters. Array fields can be swept with vmap; static ones fix shapes."""

    eps: float = 0.2              # merge radius, normalised units (a fifth of a feature range)
    beta: float = 0.2             # running-mean rate of the merge rule
    lost_value: float = 2.0       # |constant| given to the features of an object out of view
    split: lm.SplitRule = lm.SplitRule()
    alpha: float = 0.25           # Q-learning rate
    gamma: float = 0.9            # discount (module docstring: measured against 0.95 and 0.99)
    explore: float = 0.1          # random action 10 % of the time
    reward_goal: float = 1.0
    reward_step: float = -0.1     # the paper's "-0.1 otherwise"; where it is paid: `reward_on`
    reward_on: str = static("action")  # "action" | "failure" | "failure_timeout" (module docstring)
    failure_value: str = static("forever")  # "forever": -0.1 / (1 - gamma); "once": -0.1
    outcome_label: str = static("action")  # policy B's "result": "action" | "trial" | "value" (docstring)
    max_action_ticks: int = 60    # an action that has not left its state by then ends (~2 s)
    tie_break: str = static("random")  # equal Q: "random" action, or the "first" in index order
    q_init: str = static("otherwise")  # Q before any update: -0.1 / (1 - gamma) ("otherwise"), or 0
    replan: bool = True           # Eq. (3) every tick; False: once per action, then repeated
    settle_ticks: int = 0         # a datum needs its primitive on this many ticks before as well
    data_capacity: int = static(6144)
    region_capacity: int = static(64)
    num_trials: int = static(1110)
    max_splits: int = static(16)  # split tries per end-of-trial segmentation
    kmeans_iters: int = static(8)
    num_neighbours: int = static(0)  # targets: the k states nearest to z (0: every state)
    action_set: str = static("goal")  # "goal" | "targets" | "primitives" (module docstring)
    on_full: str = static("evict")  # "evict": documented eviction rule; "error": CapacityError

    def validate(self) -> "Method2Config":
        if self.action_set not in ACTION_SETS:
            raise ParamError(f"action_set={self.action_set!r} must be one of {ACTION_SETS}")
        if self.reward_on not in REWARD_ON:
            raise ParamError(f"reward_on={self.reward_on!r} must be one of {REWARD_ON}")
        if self.failure_value not in FAILURE_VALUES:
            raise ParamError(f"failure_value={self.failure_value!r} must be one of {FAILURE_VALUES}")
        if self.outcome_label not in OUTCOME_LABELS:
            raise ParamError(f"outcome_label={self.outcome_label!r} must be one of {OUTCOME_LABELS}")
        if self.q_init not in Q_INITS:
            raise ParamError(f"q_init={self.q_init!r} must be one of {Q_INITS}")
        if self.tie_break not in TIE_BREAKS:
            raise ParamError(f"tie_break={self.tie_break!r} must be one of {TIE_BREAKS}")
        if self.on_full not in ON_FULL:
            raise ParamError(f"on_full={self.on_full!r} must be one of {ON_FULL}")
        if np.any(np.asarray(self.settle_ticks) < 0):
            raise ParamError(f"settle_ticks={self.settle_ticks} must be >= 0")
        for name in ("data_capacity", "region_capacity", "num_trials", "max_splits", "kmeans_iters"):
            if int(getattr(self, name)) < 1:
                raise ParamError(f"{name}={getattr(self, name)} must be >= 1")
        for name, lo, hi in (("beta", 0.0, 1.0), ("explore", 0.0, 1.0), ("gamma", 0.0, 1.0),
                             ("alpha", 0.0, 1.0)):
            v = np.asarray(getattr(self, name))
            if np.any(v < lo) or np.any(v > hi):
                raise ParamError(f"{name}={v} must be in [{lo}, {hi}]")
        if np.any(np.asarray(self.eps) <= 0):
            raise ParamError(f"eps={self.eps} must be > 0")
        return self


# --- sensing ---------------------------------------------------------------------------

def feature_objects(scene: Scene) -> np.ndarray:
    """Which object (index into Obs.visible) each feature belongs to."""
    objs = getattr(scene, "feature_objects", None)
    if objs is not None:
        return np.asarray(objs, np.int32)
    if scene.num_objects == 1:
        return np.zeros(scene.obs_dim, np.int32)
    if scene.num_objects == 2 and scene.obs_dim == 5:  # the soccer camera: ball x1, x2; goal x3..x5
        return np.array([0, 0, 1, 1, 1], np.int32)
    raise ParamError(f"scene {scene.name!r}: cannot tell which of its {scene.num_objects} objects each "
                     f"of its {scene.obs_dim} features belongs to; give it a `feature_objects` attribute")


def encode(obs: Obs, scale, objects, lost_value):
    """Normalised sensor vector with the lost-object constants (module docstring, step 1)."""
    z = obs.x / scale
    lost = ~obs.visible[objects]
    return jnp.where(lost, obs.side[objects] * lost_value, z).astype(jnp.float32)


def same_visibility(a: Obs, b: Obs):
    """No object appeared, disappeared or changed its lost side between a and b."""
    side_ok = jnp.where(a.visible, True, a.side == b.side)
    return jnp.all(a.visible == b.visible) & jnp.all(side_ok)


# --- actions ---------------------------------------------------------------------------
# Action layout of Q[R, R + M + 1]: R "go to state k" actions (Eq. (3) towards the centroid
# of state k), M repeated primitives, then one "approach the goal view" action (Eq. (3)
# towards the mean sensor vector seen just before the goals so far). `action_set` picks
# which are offered (module docstring).

def action_mask(action_set: str, targets, target_ok, r, z, observed, goal_seen, num_primitives: int,
                num_neighbours: int = 0):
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
    return jnp.zeros((num_regions, num_regions)).at[old_region, new_region].add(valid.astype(jnp.float32))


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
    num_regions: jnp.ndarray   # i32
    models: lm.LocalModels
    targets: jnp.ndarray       # f32[R, d] s_d of each state
    target_ok: jnp.ndarray     # bool[R]
    goal_view: jnp.ndarray     # f32[d] mean observed sensor vector on the tick before a goal
    goal_count: jnp.ndarray    # f32 goals behind goal_view
    Q: jnp.ndarray             # f32[R, R + M + 1]
    action_id: jnp.ndarray     # i32 actions so far (tags data for policy B)
    refused_at: jnp.ndarray    # f32[R, M] see local_models.segment


@pytree_dataclass
class TrialMetrics:
    success: jnp.ndarray
    ticks: jnp.ndarray
    event: jnp.ndarray
    num_states: jnp.ndarray            # regions after this trial's segmentation
    num_observed_states: jnp.ndarray   # of which ball and goal in view
    num_data: jnp.ndarray
    splits_a: jnp.ndarray
    splits_b: jnp.ndarray
    refused: jnp.ndarray
    capacity_hit: jnp.ndarray          # a split was wanted with the region capacity full
    data_overflow: jnp.ndarray         # cumulative observations under the eviction rule


def num_actions(config: Method2Config, num_primitives: int) -> int:
    return config.region_capacity + num_primitives + 1


def initial_q(cfg: Method2Config):
    """Q of a state-action before any experience (`q_init`): 0, or "otherwise": the value of
    the paper's "-0.1 otherwise" for ever, -0.1 / (1 - gamma) (= a failure's "forever" value)."""
    return cfg.reward_step / (1.0 - cfg.gamma) if cfg.q_init == "otherwise" else 0.0


def init_learner(config: Method2Config, dim: int, num_primitives: int) -> Learner:
    R, M = config.region_capacity, num_primitives
    data = lm.empty_data(config.data_capacity, dim)
    return Learner(data=data, num_regions=jnp.int32(1),
                   models=lm.fit_models(data, R, M, config.split.ridge, config.split.weight_cap),
                   targets=jnp.zeros((R, dim)), target_ok=jnp.zeros(R, bool),
                   goal_view=jnp.zeros(dim), goal_count=jnp.float32(0.0),
                   Q=jnp.full((R, num_actions(config, M)), initial_q(config), jnp.float32),
                   action_id=jnp.int32(0),
                   refused_at=jnp.zeros((R, M)))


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


def make_trainer(config: Method2Config, scene: Scene, params, params_after=None,
                 change_trial=None) -> Trainer:
    """The pieces of `make_train`, for running in chunks (progress bars, checkpoints).

    `params_after` / `change_trial`: the scene params switch to `params_after` from trial
    `change_trial` on (the environment change of Fig. 15).
    """
    config.validate()
    M, d = scene.num_primitives, scene.obs_dim
    R = config.region_capacity
    scale = jnp.asarray(scene.feature_scale)
    objects = jnp.asarray(feature_objects(scene))
    if (params_after is None) != (change_trial is None):
        raise ParamError("give both params_after and change_trial, or neither")

    def params_at(trial):
        if params_after is None:
            return params
        return jax.tree.map(lambda a, b: jnp.where(trial >= change_trial, b, a), params, params_after)

    def mask_at(L, r, z, obs):
        return action_mask(config.action_set, L.targets, L.target_ok, r, z, obs.observed,
                           L.goal_count > 0, M, config.num_neighbours)

    def run_trial(cfg, L: Learner, key, p):
        enc = lambda o: encode(o, scale, objects, cfg.lost_value)  # noqa: E731
        k_reset, k_loop = jax.random.split(key)
        s0 = scene.reset(k_reset, p)
        first_id = L.action_id  # the trial's first action (policy B with outcome_label="trial")

        def body(c):
            st, cur_r, cur_a, cur_v, a_ticks, first, prev_prim, run_len, last_seen, L, k = c
            k, k_act = jax.random.split(k)
            z = enc(st.obs)
            last_seen = jnp.where(st.obs.observed, z, last_seen)
            d2 = lm.sq_dists(L.data.s, z)  # shared by the classification and the merge rule
            r = lm.classify(L.data, z, d2)
            changed = first | (r != cur_r) | (a_ticks >= cfg.max_action_ticks)
            mask = mask_at(L, r, z, st.obs)
            finish = changed & ~first
            Q = _q_update(L.Q, cur_r, cur_a, step_reward(cfg) + cfg.gamma * masked_max(L.Q[r], mask),
                          cfg.alpha, finish)
            # Policy B's label of the action that just ended (outcome_label): "action" and "value"
            # label every action, "trial" only the whole trial at its end.
            per_action = cfg.outcome_label != "trial"
            v_next = masked_max(L.Q[r], mask)
            desirable = (v_next > cur_v).astype(jnp.float32) if cfg.outcome_label == "value" else 0.0
            data = lm.label_outcome(L.data, L.action_id, desirable, finish & per_action)
            act_id = L.action_id + finish
            a_new = epsilon_greedy(Q[r], mask, k_act, cfg.explore, config.tie_break)
            cur_a = jnp.where(changed, a_new, cur_a)
            cur_r = jnp.where(changed, r, cur_r)
            cur_v = jnp.where(changed, masked_max(Q[r], mask), cur_v)
            a_ticks = jnp.where(changed, 0, a_ticks)
            prim = jnp.where(changed | cfg.replan,
                             primitive_for(cur_a, r, z, L.models, L.targets, L.goal_view), prev_prim)
            nst = scene.step(st, prim, p)
            z2 = enc(nst.obs)
            # Ticks in a row this primitive has been applied. z2 - z shows the motion of earlier
            # ticks (image delay, motor lag), so a datum is recorded only once that motion was
            # this primitive's too (`settle_ticks`).
            run_len = jnp.where(first | (prim != prev_prim), 1, run_len + 1)
            keep = same_visibility(st.obs, nst.obs) & (nst.event == RUNNING) & (run_len > cfg.settle_ticks)
            data, _ = lm.add_datum(data, z, z2 - z, prim, r, st.obs.observed, act_id,
                                   cfg.eps, cfg.beta, keep, d2)
            # The trial ended during this tick: the last action's terminal update.
            done = nst.event != RUNNING
            goal = nst.event == GOAL

            def terminal(Q):
                r2 = lm.classify(data, z2)
                mask2 = mask_at(L, r2, z2, nst.obs)
                target = terminal_target(cfg, nst.event, masked_max(Q[r2], mask2))
                return _q_update(Q, cur_r, cur_a, target, cfg.alpha, True)

            Q = jax.lax.cond(done, terminal, lambda Q: Q, Q)
            data = lm.label_outcome(data, act_id, goal, done, None if per_action else first_id)
            # The goal view: running mean of the last observed vector before each goal.
            n_g = L.goal_count + goal
            gv = jnp.where(goal, L.goal_view + (last_seen - L.goal_view) / jnp.maximum(n_g, 1.0),
                           L.goal_view)
            L = L.replace(data=data, Q=Q, action_id=act_id + done, goal_view=gv, goal_count=n_g)
            return nst, cur_r, cur_a, cur_v, a_ticks + 1, jnp.bool_(False), prim, run_len, last_seen, L, k

        init = (s0, jnp.int32(0), jnp.int32(0), jnp.float32(0.0), jnp.int32(0), jnp.bool_(True), jnp.int32(0),
                jnp.int32(0), jnp.zeros(d), L, k_loop)
        final, *_, L, _ = jax.lax.while_loop(lambda c: c[0].event == RUNNING, body, init)
        return final, L

    def end_of_trial(cfg, L: Learner):
        old = L.data.region
        data, nr, models, refused, stats = lm.segment(L.data, L.num_regions, cfg.split, R, M,
                                                      config.max_splits, config.kmeans_iters,
                                                      L.refused_at)
        T = transition_matrix(old, data.region, data.valid, R)
        Q = jnp.where(nr > L.num_regions, reuse_q(L.Q, T, initial_q(cfg)), L.Q)
        targets, ok = region_targets(data, nr, R)
        return L.replace(data=data, num_regions=nr, models=models, targets=targets, target_ok=ok,
                         Q=Q, refused_at=refused), stats

    def init():
        return init_learner(config, d, M)

    def run(L: Learner, key, trials, cfg: Method2Config = config):
        def one(L, trial):
            final, L = run_trial(cfg, L, jax.random.fold_in(key, trial), params_at(trial))
            L, stats = end_of_trial(cfg, L)
            metrics = TrialMetrics(
                success=final.event == GOAL, ticks=final.t, event=final.event,
                num_states=L.num_regions, num_observed_states=jnp.sum(L.target_ok).astype(jnp.int32),
                num_data=L.data.size, splits_a=stats.splits_a, splits_b=stats.splits_b,
                refused=stats.refused, capacity_hit=stats.capacity_hit, data_overflow=L.data.overflow)
            return L, metrics

        return jax.lax.scan(one, L, jnp.asarray(trials, jnp.int32))

    def train(key, cfg: Method2Config = config):
        return run(init(), key, jnp.arange(config.num_trials), cfg)

    return Trainer(init=init, run=run, train=train)


def check_capacity(config: Method2Config, metrics: TrialMetrics) -> dict:
    """Host-side capacity report; raises CapacityError under `on_full="error"`."""
    overflow = int(np.max(np.asarray(metrics.data_overflow)))
    region_hit = bool(np.any(np.asarray(metrics.capacity_hit)))
    report = {"data_overflow": overflow, "region_capacity_hit": region_hit,
              "data_capacity": config.data_capacity, "region_capacity": config.region_capacity}
    if config.on_full == "error" and (overflow or region_hit):
        what = (f"data_capacity={config.data_capacity} was full for {overflow} observations"
                if overflow else f"region_capacity={config.region_capacity} stopped wanted splits")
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
    explore: jnp.ndarray            # 0: the greedy policy; 0.1: the learner's own behaviour
    action_set: str = static("goal")
    num_neighbours: int = static(0)
    tie_break: str = static("random")

    @classmethod
    def from_learner(cls, learner: Learner, scene: Scene, config: Method2Config,
                     explore: float = 0.0) -> "Method2Policy":
        return cls(data=learner.data, models=learner.models, targets=learner.targets,
                   target_ok=learner.target_ok, goal_view=learner.goal_view,
                   goal_count=learner.goal_count, Q=learner.Q,
                   scale=jnp.asarray(scene.feature_scale), objects=jnp.asarray(feature_objects(scene)),
                   lost_value=jnp.asarray(config.lost_value, jnp.float32),
                   max_action_ticks=jnp.asarray(config.max_action_ticks, jnp.int32),
                   replan=jnp.asarray(config.replan), explore=jnp.asarray(explore, jnp.float32),
                   action_set=config.action_set,
                   num_neighbours=config.num_neighbours, tie_break=config.tie_break)

    @property
    def num_primitives(self) -> int:
        return self.models.b.shape[1]

    def state_of(self, obs: Obs):
        z = encode(obs, self.scale, self.objects, self.lost_value)
        return lm.classify(self.data, z), z

    def init(self, obs):
        return M2Carry(state=jnp.int32(-1), action=jnp.int32(0), ticks=jnp.int32(0),
                       primitive=jnp.int32(0))

    def act(self, carry: M2Carry, obs, key):
        r, z = self.state_of(obs)
        changed = (r != carry.state) | (carry.ticks >= self.max_action_ticks)
        mask = action_mask(self.action_set, self.targets, self.target_ok, r, z, obs.observed,
                           self.goal_count > 0, self.num_primitives, self.num_neighbours)
        # Ties broken as the learner's own greedy choice does (epsilon_greedy, tie_break).
        tie_key = key if self.tie_break == "random" else None
        a = jnp.where(changed, jnp.where(self.explore > 0,
                                         epsilon_greedy(self.Q[r], mask, key, self.explore, self.tie_break),
                                         greedy(self.Q[r], mask, tie_key)), carry.action)
        prim = jnp.where(changed | self.replan,
                         primitive_for(a, r, z, self.models, self.targets, self.goal_view), carry.primitive)
        return prim, M2Carry(state=r, action=a, ticks=jnp.where(changed, 1, carry.ticks + 1),
                             primitive=prim)


__all__ = ["Method2Config", "Learner", "TrialMetrics", "CapacityError", "ACTION_SETS", "make_train",
           "make_trainer", "Trainer", "init_learner", "num_actions", "check_capacity", "feature_objects", "encode",
           "same_visibility", "action_mask", "desired_primitive", "primitive_for", "transition_matrix",
           "reuse_weights", "reuse_q", "region_targets", "Method2Policy", "M2Carry"]
