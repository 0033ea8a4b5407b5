"""``netmorl.testing.check_env`` must catch broken environments, each with a message naming
the broken contract. Every env here is a small :class:`LocalEnv` with one deliberate bug."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from netmorl import graphs
from netmorl.envs import EnvState, LocalEnv
from netmorl.testing import check_env


def coin(nbr: jax.Array, mask: jax.Array, a: jax.Array) -> jax.Array:
    """Next state 0 or 1 with probability 1/2 each, whatever the neighbours do."""
    return jnp.array([0.5, 0.5])


def absorbing_coin(nbr: jax.Array, mask: jax.Array, a: jax.Array) -> jax.Array:
    """A fair coin until the agent reaches state 1, which it never leaves."""
    return jnp.where(nbr[0] == 1, jnp.array([0.0, 1.0]), jnp.array([0.5, 0.5]))


def zero_reward(nbr: jax.Array, mask: jax.Array, a: jax.Array, nxt: jax.Array) -> jax.Array:
    return jnp.zeros(1)


def active_reward(nbr: jax.Array, mask: jax.Array, a: jax.Array, nxt: jax.Array) -> jax.Array:
    """−1 while the agent has not reached state 1 (zero afterwards, as absorbing demands)."""
    return -jnp.atleast_1d(nbr[0] == 0).astype(jnp.float32)


def toy(transition: Any = absorbing_coin, reward: Any = active_reward,
        terminal: Any = lambda s: s == 1, cls: type[LocalEnv] = LocalEnv) -> LocalEnv:
    return cls(graphs.ring(3), num_states=2, num_actions=2, objectives=("cost",), horizon=4,
               transition=transition, reward=reward, terminal=terminal)


def test_a_correct_toy_passes() -> None:
    check_env(toy(), parallel=False)


def test_terminal_state_that_is_left_again() -> None:
    with pytest.raises(AssertionError, match="not absorbing"):
        check_env(toy(transition=coin), parallel=False)


def test_reward_after_done() -> None:
    def always(nbr: jax.Array, mask: jax.Array, a: jax.Array, nxt: jax.Array) -> jax.Array:
        return -jnp.ones(1)

    with pytest.raises(AssertionError, match="done agent received a nonzero reward"):
        check_env(toy(reward=always), parallel=False)


def test_non_finite_reward() -> None:
    def nan(nbr: jax.Array, mask: jax.Array, a: jax.Array, nxt: jax.Array) -> jax.Array:
        return jnp.full(1, jnp.nan)

    with pytest.raises(AssertionError, match="non-finite"):
        check_env(toy(transition=coin, reward=nan, terminal=None), parallel=False)


def test_probabilities_that_do_not_sum_to_one() -> None:
    def leaky(nbr: jax.Array, mask: jax.Array, a: jax.Array) -> jax.Array:
        return jnp.array([0.5, 0.4])

    with pytest.raises(AssertionError, match="probability distributions"):
        check_env(toy(transition=leaky, reward=zero_reward, terminal=None), parallel=False)


class SkewedStep(LocalEnv):
    """Samples from (0.2, 0.8) where transition_probs says (0.5, 0.5): only frequencies tell."""

    def step(self, key: jax.Array, state: EnvState, actions: jax.Array) -> Any:
        nxt = jax.random.bernoulli(key, 0.8, state.states.shape).astype(jnp.int32)
        rewards = self.reward(state.states, actions, nxt)
        return EnvState(nxt, state.t + 1), rewards, self.terminal(nxt)


def test_step_that_disagrees_with_transition_probs() -> None:
    env = toy(transition=coin, reward=zero_reward, terminal=None, cls=SkewedStep)
    with pytest.raises(AssertionError, match="frequency"):
        check_env(env, parallel=False)


class SharedNoise(LocalEnv):
    """One draw per agent, copied to every batch entry: a classic batching bug."""

    def step(self, key: jax.Array, state: EnvState, actions: jax.Array) -> Any:
        one = jax.random.bernoulli(key, 0.5, state.states.shape[1:]).astype(jnp.int32)
        nxt = jnp.broadcast_to(one, state.states.shape)
        rewards = self.reward(state.states, actions, nxt)
        return EnvState(nxt, state.t + 1), rewards, self.terminal(nxt)


def test_noise_shared_across_the_batch() -> None:
    env = toy(transition=coin, reward=zero_reward, terminal=None, cls=SharedNoise)
    with pytest.raises(AssertionError, match="shares its noise across the batch"):
        check_env(env, parallel=False)


class IgnoresKey(LocalEnv):
    def step(self, key: jax.Array, state: EnvState, actions: jax.Array) -> Any:
        return super().step(jax.random.key(0), state, actions)


def test_step_that_ignores_its_key() -> None:
    env = toy(transition=coin, reward=zero_reward, terminal=None, cls=IgnoresKey)
    with pytest.raises(AssertionError, match="does step use its key"):
        check_env(env, parallel=False)


class WrongDtype(LocalEnv):
    def step(self, key: jax.Array, state: EnvState, actions: jax.Array) -> Any:
        nxt, rewards, done = super().step(key, state, actions)
        return nxt, rewards, done.astype(jnp.int32)


def test_done_of_the_wrong_dtype() -> None:
    with pytest.raises(AssertionError, match="step done: dtype int32, expected bool"):
        check_env(toy(cls=WrongDtype), parallel=False)


class PythonBranch(LocalEnv):
    def step(self, key: jax.Array, state: EnvState, actions: jax.Array) -> Any:
        if jnp.any(actions > 0):  # a Python branch on a traced value
            actions = actions - 1
        return super().step(key, state, actions)


def test_step_that_cannot_be_jitted() -> None:
    with pytest.raises(AssertionError, match="not jit- and vmap-able"):
        check_env(toy(cls=PythonBranch), parallel=False)


class WrongDone(LocalEnv):
    def step(self, key: jax.Array, state: EnvState, actions: jax.Array) -> Any:
        nxt, rewards, done = super().step(key, state, actions)
        return nxt, rewards, jnp.zeros_like(done)


def test_done_that_disagrees_with_terminal() -> None:
    with pytest.raises(AssertionError, match="differs from terminal"):
        check_env(toy(cls=WrongDone), parallel=False)


def test_initial_distribution_that_is_not_normalised() -> None:
    env = toy()
    env._rho = np.array([[0.5, 0.4]] * 3)
    with pytest.raises(AssertionError, match="rows must be distributions"):
        check_env(env, parallel=False)
