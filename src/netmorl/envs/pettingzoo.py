"""The PettingZoo / MOMAland view of a networked environment: one episode, NumPy in and out.

:class:`NetworkedParallelEnv` wraps any :class:`~netmorl.envs.base.NetworkedEnv` as a
PettingZoo ``ParallelEnv`` that follows MOMAland's ``MOParallelEnv`` contract:

* agents ``agent_0 … agent_{n-1}`` (``possible_agents``; ``agents`` shrinks as they finish);
* observation of agent i: ``env.observation(states)[i]``, an integer in
  ``Discrete(env.num_observations)`` (the node id on robot paths, the local state otherwise);
* actions ``Discrete(A)``; every live agent must act, with an integer in ``0..A-1``;
* rewards: ``np.ndarray`` float32 of shape ``(M,)`` in the env's objective order, with
  ``reward_space(agent)`` a ``Box`` of that shape;
* ``terminations`` from ``env.terminal`` (absorbing), ``truncations`` at the horizon ``H``;
* ``reset(seed=s)`` draws everything from ``jax.random.key(s)``: the same seed gives the same
  episode for the same actions, also on stochastic environments such as ``epidemic-v0``;
  ``reset()`` without a seed continues the current key stream (the first unseeded reset takes
  a fresh seed from the operating system, as Gymnasium does);
* ``render_mode="rgb_array"``: :meth:`render` returns ``env.render_rgb(states)``,
  ``[H, W, 3]`` uint8.

The step runs the environment's own jitted functional core on a batch of one, so the view and
the vectorized code cannot drift apart. For MOMAland's AEC form use
``momaland.utils.conversions.mo_parallel_to_aec(env.parallel_env())``.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.spaces import Box, Discrete
from pettingzoo import ParallelEnv

# Not imported from netmorl.envs.base, which builds this view (NetworkedEnv.parallel_env): the
# two modules would import each other. Here ``env`` is a NetworkedEnv and a state an EnvState.
NetworkedEnv = Any
EnvState = Any

__all__ = ["NetworkedParallelEnv", "agent_name"]

_RENDER_MODES = ("rgb_array",)


def agent_name(i: int) -> str:
    """PettingZoo name of agent ``i``: ``"agent_i"``."""
    return f"agent_{i}"


def _core_reset(env: NetworkedEnv, key: jax.Array) -> tuple[EnvState, jax.Array]:
    """Reset a batch of one: ``key → (state [1, n], observations [n])``."""
    state = env.reset(key, 1)
    return state, env.observation(state.states)[0]


def _core_step(
    env: NetworkedEnv, key: jax.Array, state: EnvState, actions: jax.Array
) -> tuple[EnvState, jax.Array, jax.Array, jax.Array]:
    """Step a batch of one: ``actions [n] → (state, obs [n], rewards [n, M], done [n])``."""
    nxt, rewards, done = env.step(key, state, actions[None, :])
    return nxt, env.observation(nxt.states)[0], rewards[0], done[0]


_CORE_ATTRIBUTE = "_netmorl_parallel_core"


def _jitted_core(env: NetworkedEnv) -> tuple[Any, Any]:
    """``(reset, step)`` of a batch of one, jitted once per environment instance and kept on
    it, so every view of the same env shares the compiled code. (A module-level weak map would
    never free an env: the jitted functions hold it.)"""
    core = getattr(env, _CORE_ATTRIBUTE, None)
    if core is None:
        core = (
            jax.jit(functools.partial(_core_reset, env)),
            jax.jit(functools.partial(_core_step, env)),
        )
        setattr(env, _CORE_ATTRIBUTE, core)
    return core  # type: ignore[no-any-return]


class NetworkedParallelEnv(ParallelEnv):  # type: ignore[misc]
    """PettingZoo ``ParallelEnv`` (MOMAland ``MOParallelEnv`` contract) over a networked env.

    Args:
        env: the environment to view.
        render_mode: ``None`` or ``"rgb_array"``.

    See the module docstring for the contract. ``reward_spaces`` uses the bounds from an
    optional ``env.reward_bounds() -> (low [M], high [M])`` and is unbounded otherwise.
    """

    metadata: dict[str, Any] = {"render_modes": list(_RENDER_MODES), "is_parallelizable": True}

    def __init__(self, env: NetworkedEnv, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in _RENDER_MODES:
            raise ValueError(
                f"unsupported render_mode {render_mode!r}; choose None or one of "
                f"{list(_RENDER_MODES)}"
            )
        self.env = env
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "name": env.env_id or type(env).__name__}
        spec = env.spec
        self.possible_agents: list[str] = [agent_name(i) for i in range(spec.n)]
        self.agents: list[str] = []
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        # One space object per agent, built once: PettingZoo checks that the same object
        # comes back, and seeding an action space must stick.
        self.observation_spaces = {a: Discrete(env.num_observations) for a in self.possible_agents}
        self.action_spaces = {a: Discrete(spec.num_actions) for a in self.possible_agents}
        low, high = self._reward_bounds()
        self.reward_spaces = {
            a: Box(low=low, high=high, shape=(spec.num_objectives,), dtype=np.float32)
            for a in self.possible_agents
        }
        self._reset_fn, self._step_fn = _jitted_core(env)
        self._key: jax.Array | None = None
        self._state: EnvState | None = None
        self._obs = np.zeros(spec.n, dtype=np.int64)
        self._t = 0

    # ---- spaces --------------------------------------------------------------------------
    def observation_space(self, agent: str) -> gymnasium.spaces.Space:
        return self.observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> gymnasium.spaces.Space:
        return self.action_spaces[self._check_agent(agent)]

    def reward_space(self, agent: str) -> gymnasium.spaces.Space:
        """``Box`` of shape ``(M,)`` holding agent ``agent``'s reward vector."""
        return self.reward_spaces[self._check_agent(agent)]

    @property
    def num_objectives(self) -> int:
        """``M``."""
        return self.env.spec.num_objectives

    # ---- episode -------------------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.int64], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` (an int) makes it reproducible. ``options`` is unused."""
        del options
        if seed is not None:
            if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
                raise ValueError(f"seed must be an integer or None, got {seed!r}")
            if not 0 <= seed < 2**32:  # JAX keys take 32-bit seeds; larger ones would wrap
                raise ValueError(f"seed must lie in [0, 2**32 - 1], got {seed!r}")
            self._key = jax.random.key(int(seed))
        elif self._key is None:
            fresh = np.random.SeedSequence().generate_state(1)[0]  # OS entropy, as Gymnasium
            self._key = jax.random.key(int(fresh))
        self._state, obs = self._reset_fn(self._next_key())
        self._obs = np.asarray(obs, dtype=np.int64)
        self._t = 0
        self.agents = list(self.possible_agents)
        return self._observations(self.agents), {a: {} for a in self.agents}

    def step(self, actions: Mapping[str, Any]) -> tuple[
        dict[str, np.int64],
        dict[str, np.ndarray],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Advance every live agent by one step.

        Args:
            actions: one integer action in ``0..A-1`` for every live agent (agents already
                done take none).

        Returns:
            ``(observations, rewards, terminations, truncations, infos)`` keyed by the agents
            that were live before the step; rewards are float32 ``(M,)`` arrays.
        """
        if self._state is None or self._key is None:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise RuntimeError("the episode is over (every agent is done); call reset()")
        joint = self._joint_action(actions)
        self._state, obs, rewards, done = self._step_fn(
            self._next_key(), self._state, jnp.asarray(joint)
        )
        obs, rewards, done = jax.device_get((obs, rewards, done))
        self._obs = np.asarray(obs, dtype=np.int64)
        self._t += 1
        at_horizon = self._t >= self.env.spec.horizon
        live = self.agents
        rewards = np.asarray(rewards, dtype=np.float32)
        rew = {a: rewards[self._index[a]].copy() for a in live}
        term = {a: bool(done[self._index[a]]) for a in live}
        trunc = {a: bool(at_horizon and not term[a]) for a in live}
        self.agents = [a for a in live if not (term[a] or trunc[a])]
        return self._observations(live), rew, term, trunc, {a: {} for a in live}

    def _joint_action(self, actions: Mapping[str, Any]) -> np.ndarray:
        """Validate a PettingZoo action dict → ``[n]`` int32 joint action (0 for done agents,
        whose absorbing state ignores it)."""
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict from agent name to action, got {actions!r}")
        live = set(self.agents)
        for agent in actions:
            if agent not in self._index:
                raise ValueError(f"unknown agent {agent!r} in actions; agents are {self.agents}")
            if agent not in live:
                raise ValueError(f"agent {agent!r} is already done and takes no action")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}")
        joint = np.zeros(self.env.spec.n, dtype=np.int32)
        num_actions = self.env.spec.num_actions
        for agent, action in actions.items():
            value = _as_int(action)
            if value is None:
                raise ValueError(
                    f"action {action!r} of {agent} is not an integer in 0..{num_actions - 1}"
                )
            if not 0 <= value < num_actions:
                raise ValueError(
                    f"action {value} of {agent} is out of range: actions are 0..{num_actions - 1}"
                )
            joint[self._index[agent]] = value
        return joint

    def _next_key(self) -> jax.Array:
        """Advance the key stream: ``key → (key', sub)``, returning ``sub``. Split outside the
        jitted core, so the splitting compiles once per process, not once per env."""
        assert self._key is not None
        self._key, sub = jax.random.split(self._key)
        return sub

    def _observations(self, agents: list[str]) -> dict[str, np.int64]:
        return {a: np.int64(self._obs[self._index[a]]) for a in agents}

    # ---- extras --------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        """Global state: every agent's observation, ``[n]`` int64."""
        return self._obs.copy()

    def local_states(self) -> np.ndarray:
        """The functional core's ``[n]`` int32 local states (what ``env.render_rgb`` takes)."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return np.asarray(self._state.states[0])

    def render(self) -> np.ndarray | None:
        """``[H, W, 3]`` uint8 picture in ``rgb_array`` mode; ``None`` (with a warning) when no
        render mode was chosen."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass 'rgb_array'")
            return None
        states = None if self._state is None else self.local_states()
        return self.env.render_rgb(states)

    def close(self) -> None:
        """Nothing to release (rendering draws off-screen)."""

    def _check_agent(self, agent: str) -> str:
        if agent not in self._index:
            raise ValueError(
                f"unknown agent {agent!r}; agents are agent_0 … agent_{len(self._index) - 1}"
            )
        return agent

    def _reward_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        m = self.env.spec.num_objectives
        bounds = getattr(self.env, "reward_bounds", None)
        if bounds is None:
            return np.full(m, -np.inf, np.float32), np.full(m, np.inf, np.float32)
        low, high = bounds()
        return np.asarray(low, np.float32).reshape(m), np.asarray(high, np.float32).reshape(m)


def _as_int(action: Any) -> int | None:
    """The integer value of a Python / NumPy integer or 0-d integer array, else ``None``."""
    if isinstance(action, bool | np.bool_):
        return None
    if isinstance(action, int | np.integer):
        return int(action)
    if isinstance(action, np.ndarray | jax.Array) and action.shape == () and np.issubdtype(
        action.dtype, np.integer
    ):
        return int(action)
    return None
