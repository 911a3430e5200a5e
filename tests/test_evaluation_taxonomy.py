"""The failure taxonomy of the evaluation harness: stuck / loop / other time-outs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.learning.policy import Policy
from sensorseg_jax.pytree import pytree_dataclass
from sensorseg_jax.scenes import make_scene

SCENE = make_scene("paper")
PARAMS = SCENE.default_params().replace(trial_ticks=100)
N = 64
STARTS = ev.make_starts(SCENE, PARAMS, N, seed=0)
NAMES = SCENE.primitive_names
SL, SR, FL, BL = (NAMES.index(n) for n in ("spin_left", "spin_right", "fwd_left", "back_left"))

# Hand-made behaviours, one per trial (picked from the start's ball position x2):
#   0  spin left 5 ticks, spin right 5 ticks, forever       -> loop
#   1  spin left throughout                                 -> stuck
#   2  spin_left, spin_right, fwd_left, back_left each tick -> other (4 distinct primitives)
#   3  spin left 70 ticks, then right: one switch in the last 64 ticks -> other
PATTERNS = jnp.array([[SL, SR, SL, SR], [SL, SL, SL, SL], [SL, SR, FL, BL], [SL, SR, SL, SR]])
PERIODS = jnp.array([5, 1, 1, 70])


def mode_of(x2):
    return jnp.clip(jnp.floor((x2 + 270.0) / 540.0 * 4), 0, 3).astype(jnp.int32)


@pytree_dataclass
class Mixed(Policy):
    """Plays PATTERNS[mode] (entries held PERIODS[mode] ticks); carry (mode, tick)."""

    def init(self, obs):
        return mode_of(obs.x[1]), jnp.int32(0)

    def act(self, carry, obs, key):
        mode, t = carry
        prim = PATTERNS[mode][(t // PERIODS[mode]) % 4]
        return prim.astype(jnp.int32), (mode, t + 1)


@pytest.fixture(scope="module")
def mixed():
    final, recent = ev.run_trials(SCENE, PARAMS, STARTS, Mixed(), record=True)
    return final, recent, np.asarray(mode_of(STARTS.obs.x[:, 1]))


def test_counts_partition_the_trials(mixed):
    final, recent, modes = mixed
    out = ev.summarize(final, recent)
    tax = out["taxonomy"]
    assert tax["goal"] == out["successes"]
    assert tax["goal"] + tax["ball_out"] + tax["robot_out"] + tax["timeout"] == out["trials"] == N
    assert tax["timeout_stuck"] + tax["timeout_loop"] + tax["timeout_other"] == tax["timeout"]
    assert out["failures"] == {k: tax[k] for k in ("ball_out", "robot_out", "timeout")}
    assert sum(out["failures"].values()) + out["successes"] == N


def test_each_hand_made_behaviour_lands_in_its_kind(mixed):
    final, recent, modes = mixed
    assert set(modes.tolist()) == {0, 1, 2, 3}, "the starts should exercise every behaviour"
    timed_out = np.asarray(final.event) == ev.TIMEOUT
    assert timed_out[modes != 2].all()  # turning in place never ends a trial
    stuck, loop, other = ev.timeout_kinds(recent, final.t, timed_out)
    assert loop[modes == 0].all() and not loop[modes != 0].any()
    assert stuck[modes == 1].all() and not stuck[modes != 1].any()
    assert other[(modes >= 2) & timed_out].all() and not other[modes <= 1].any()
    tax = ev.summarize(final, recent)["taxonomy"]
    assert tax["timeout_loop"] == int((modes == 0).sum()) and tax["timeout_stuck"] == int(
        (modes == 1).sum()
    )


def test_recording_leaves_the_final_states_unchanged(mixed):
    final, recent, _ = mixed
    plain = ev.run_trials(SCENE, PARAMS, STARTS, Mixed())
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(final)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert recent.shape == (N, ev.RECENT_WINDOW) and recent.dtype == jnp.int8
    out = ev.summarize(plain)  # no record: the kinds are left open
    assert out["taxonomy"]["timeout_loop"] is None and out["taxonomy"]["timeout_stuck"] is None


def test_window_stats_on_hand_made_records():
    w = ev.RECENT_WINDOW
    rec = np.zeros((4, w), np.int8)
    rec[0] = 3  # one primitive throughout
    rec[1, ::2], rec[1, 1::2] = 6, 7  # alternating every tick
    rec[2] = np.arange(w) % 5  # five primitives
    rec[3, :10] = [1, 2, 1, 2, 1, 0, 0, 0, 0, 0]  # a 10-tick trial: slots 0..9
    ticks = np.array([500, 500, 500, 10])
    distinct, switches = ev.window_stats(rec, ticks)
    assert distinct.tolist() == [1, 2, 5, 3]
    assert switches.tolist() == [0, w - 1, w - 1, 5]
    stuck, loop, other = ev.timeout_kinds(rec, ticks, np.array([True, True, True, False]))
    assert stuck.tolist() == [True, False, False, False]
    assert loop.tolist() == [False, True, False, False]
    assert other.tolist() == [False, False, True, False]


def test_window_is_read_in_time_order_from_the_ring():
    # t = 70: slots 6..63 hold ticks 6..63 and slots 0..5 hold ticks 64..69
    w = ev.RECENT_WINDOW
    rec = np.full((1, w), 6, np.int8)
    rec[0, :6] = 7  # the last 6 ticks switched to spin_right
    distinct, switches = ev.window_stats(rec, np.array([70]))
    assert distinct.tolist() == [2] and switches.tolist() == [1]


@pytree_dataclass
class SeesState(Policy):
    """Checks it is handed the SceneState: spins left on even true ticks, right on odd ones."""

    sees_state = True

    def act(self, carry, state, key):
        return jnp.where(state.t % 2 == 0, SL, SR).astype(jnp.int32), carry


def test_a_sees_state_policy_gets_the_scene_state():
    tax = ev.evaluate(SCENE, PARAMS, STARTS, SeesState())["taxonomy"]
    assert tax["timeout_loop"] == N


def test_a_shrinking_batch_keeps_every_trial_and_its_record():
    """`run_trials(..., shrink=True)` gathers the trials still running into an eighth of the
    batch once no more run. Every final state and every trial's record must be those of the
    full batch, for a policy that draws from its keys, in a small field where the trials end
    apart (mutations caught: the gathered trials' record not written back; the record's rows
    indexed over the whole batch, not the gathered one)."""
    from sensorseg_jax.learning.policy import EpsilonPolicy, RepeatPrimitive
    from sensorseg_jax.params import GridParams

    grid = make_scene("gridworld")
    small = GridParams(size=10.0, goal_radius=2.5, trial_ticks=300)
    policy = EpsilonPolicy(
        base=RepeatPrimitive(primitive=0), epsilon=jnp.float32(0.8), num_primitives=4
    )
    starts = grid.reset_batch(jax.random.PRNGKey(4), small, 128)
    full, full_recent = ev.run_trials(grid, small, starts, policy, seed=2, record=True)
    shrunk, recent = ev.run_trials(grid, small, starts, policy, seed=2, record=True, shrink=True)
    for a, b in zip(jax.tree.leaves(full), jax.tree.leaves(shrunk)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(full_recent), np.asarray(recent))
    ticks = np.sort(np.asarray(full.t))[::-1]
    assert ticks[128 // 8] < ticks[0]  # trials ran on after the gather: the small batch stepped
    assert (np.asarray(full.event) == ev.TIMEOUT).sum() > 0  # and some of them time out
    assert ev.summarize(full, full_recent) == ev.summarize(shrunk, recent)
