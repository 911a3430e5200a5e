"""The policy interface the evaluation harness runs, the same for every method.

A policy is a pytree (its tables and models are leaves) with two pure methods:
`init(obs)` gives the per-env carry at the trial start, `act(carry, obs, key)`
gives (primitive, carry) every tick. "Repeat the action until the state changes"
is a carry that remembers the state and the primitive it chose there.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sensorseg_jax.pytree import pytree_dataclass, static


class Policy:
    def init(self, obs):
        return ()

    def act(self, carry, obs, key):
        raise NotImplementedError


@pytree_dataclass
class Hold:
    state: jnp.ndarray  # i32 state the current action was chosen in (-1: none yet)
    primitive: jnp.ndarray  # i32 primitive being repeated


def hold_until_state_changes(carry: Hold, state, choose):
    """Keep the primitive while the state is unchanged; else call `choose(state)`."""
    changed = state != carry.state
    primitive = jnp.where(changed, choose(state), carry.primitive).astype(jnp.int32)
    return primitive, Hold(state=jnp.asarray(state, jnp.int32), primitive=primitive)


def fresh_hold():
    return Hold(state=jnp.int32(-1), primitive=jnp.int32(0))


@pytree_dataclass
class RepeatPrimitive(Policy):
    """One primitive every tick: a baseline, and the simplest policy to check a scene with."""

    primitive: jnp.ndarray = 0

    def act(self, carry, obs, key):
        return jnp.asarray(self.primitive, jnp.int32), carry


@pytree_dataclass
class EpsilonPolicy(Policy):
    """`base`, but on each tick a random primitive with probability `epsilon`.

    The reading "how loops are handled" (docs/readings.md): a deterministic policy over
    states that hide part of the world can cycle for ever (with the ball lost, two goal
    cells whose greedy actions lead into each other); a little randomness at run time
    breaks such cycles. epsilon = 0 is the plain greedy policy.
    """

    base: Policy
    epsilon: jnp.ndarray
    num_primitives: int = static(8)

    def init(self, obs):
        return self.base.init(obs)

    def act(self, carry, obs, key):
        k_base, k_coin, k_prim = jax.random.split(key, 3)
        primitive, carry = self.base.act(carry, obs, k_base)
        random = jax.random.randint(k_prim, (), 0, self.num_primitives)
        explore = jax.random.uniform(k_coin) < self.epsilon
        return jnp.where(explore, random, primitive).astype(jnp.int32), carry
