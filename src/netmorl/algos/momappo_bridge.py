"""What joins MOMAland's MOMAPPO module to netmorl (used by :mod:`netmorl.algos.momappo`).

Loading MOMAland's ``discrete_momappo`` module (with stand-ins for the morl-baselines names
its script part imports), the PettingZoo view it trains on, the tabulation of its actor over
local states (so that the exact evaluator can score it), the raw reward vectors of the
episodes it plays, and the module globals its ``train`` reads (set, watched and restored).
docs/peers.md describes what each assumes.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import sys
import types
from collections.abc import Callable, Iterator
from typing import Any

import jax
import numpy as np

from netmorl.envs.base import NetworkedEnv

__all__ = [
    "EXTRA",
    "actor_inputs",
    "load_momappo",
    "local_observations",
    "momappo_globals",
    "observed_view",
    "tabulate",
    "view_for",
    "EpisodeReturns",
]

#: The optional dependency group that installs MOMAland's MOMAPPO and what it imports.
EXTRA = "peers"
_MODULE = "momaland.learning.cooperative_momappo.discrete_momappo"


# ---- loading MOMAland's MOMAPPO --------------------------------------------------------------
#: Names MOMAPPO's module imports from morl-baselines for its script part only (weight
#: schedules, OLS, logging of a Pareto front), never inside ``train``. morl-baselines requires
#: torch; where it is not installed these names are bound to functions that raise when called.
_SCRIPT_ONLY_IMPORTS: dict[str, tuple[str, ...]] = {
    "morl_baselines": (),
    "morl_baselines.common": (),
    "morl_baselines.common.weights": ("equally_spaced_weights",),
    "morl_baselines.common.evaluation": ("log_all_multi_policy_metrics",),
    "morl_baselines.multi_policy": (),
    "morl_baselines.multi_policy.linear_support": (),
    "morl_baselines.multi_policy.linear_support.linear_support": ("LinearSupport",),
}


def _script_only(name: str) -> Callable[..., Any]:
    def unavailable(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError(
            f"{name} belongs to MOMAPPO's script part (morl-baselines is not installed); "
            "netmorl calls only its train function"
        )

    return unavailable


@contextlib.contextmanager
def _script_only_modules() -> Iterator[None]:
    """Stand-ins for the morl-baselines modules while MOMAPPO's module is imported, removed
    afterwards (the real package, where installed, is used instead)."""
    try:
        importlib.import_module("morl_baselines.common.evaluation")
    except ImportError:
        pass
    else:
        yield
        return
    added = []
    for name, attributes in _SCRIPT_ONLY_IMPORTS.items():
        if name in sys.modules:
            continue
        module = types.ModuleType(name)
        for attribute in attributes:
            setattr(module, attribute, _script_only(f"{name}.{attribute}"))
        sys.modules[name] = module
        added.append(name)
    try:
        yield
    finally:
        for name in added:
            sys.modules.pop(name, None)


def load_momappo() -> types.ModuleType:
    """MOMAland's ``discrete_momappo`` module.

    Raises:
        ValueError: the ``peers`` extra is not installed (one line naming it).
    """
    if _MODULE in sys.modules:
        return sys.modules[_MODULE]
    try:
        with _script_only_modules():
            return importlib.import_module(_MODULE)
    except ImportError as err:
        missing = getattr(err, "name", None) or str(err)
        raise ValueError(
            f"--algo momappo runs MOMAland's MOMAPPO, which needs the {EXTRA} extra: "
            f"pip install 'netmorl[{EXTRA}]' (missing: {missing})"
        ) from None



# ---- the environment and the tabulated policy ------------------------------------------------
def view_for(env: NetworkedEnv) -> Any:
    """The PettingZoo view MOMAPPO trains on: one-hot observations, black death, no time."""
    return env.parallel_env(observation="one_hot", black_death=True)


def local_observations(env: NetworkedEnv) -> np.ndarray:
    """``[n, S]`` int: agent i's ``Discrete`` observation in local state s
    (``env.observation`` on states where every agent is in s; padding states, never reached,
    are read as the agent's last valid state). Assumes, as :class:`NetworkedEnv` does, that
    agent i's observation is a function of its own local state."""
    spec = env.spec
    counts = np.asarray(spec.state_counts)
    states = np.minimum(np.arange(spec.num_states)[:, None], counts[None, :] - 1)  # [S, n]
    return np.asarray(env.observation(jax.numpy.asarray(states, dtype=jax.numpy.int32))).T


def actor_inputs(env: NetworkedEnv) -> np.ndarray:
    """``[n, S, O + n]`` float32: what MOMAPPO's actor sees for agent i in local state s:
    the one-hot observation of the view followed by supersuit's agent indicator (its own
    function, applied as MOMAPPO's ``agent_indicator_v0`` applies it)."""
    from supersuit.utils.agent_indicator import change_observation

    view = view_for(env)
    observed = local_observations(env)
    n, num_states = observed.shape
    width = env.num_observations
    space = view.observation_space(view.possible_agents[0])
    rows = np.zeros((n, num_states, width + n), dtype=np.float32)
    for i in range(n):
        for s in range(num_states):
            one_hot = np.zeros(width, dtype=np.float32)
            one_hot[observed[i, s]] = 1.0
            rows[i, s] = change_observation(one_hot, space, (i, n))
    return rows


def tabulate(actor: Any, params: Any, inputs: np.ndarray) -> np.ndarray:
    """θ-equivalent logits ``[n, S, A]`` (float64) of MOMAPPO's actor:
    ``θ_i[s] = log π(· | inputs[i, s])``, so ``softmax(θ_i[s])`` is the network's action
    distribution of agent i in local state s (``inputs``: :func:`actor_inputs`)."""
    dist = actor.apply(params, jax.numpy.asarray(inputs))
    return np.asarray(jax.nn.log_softmax(dist.logits, axis=-1), dtype=np.float64)

# ---- watching MOMAland's train ---------------------------------------------------------------
#: MOMAPPO's module-level jitted functions: they read the module globals when traced, so
#: their caches are cleared whenever the globals change.
_TRACED_WITH_GLOBALS = (
    "_ma_get_pi",
    "_ma_sample_and_log_prob_from_pi",
    "_calculate_gae",
    "_update_epoch",
)


class EpisodeReturns:
    """The discounted returns ``Σ_t γ^t (1/n) Σ_i r_i(t)`` ``[M]`` of the episodes a view
    plays, collected as they end (``take`` empties the list)."""

    def __init__(self, gamma: float) -> None:
        self.gamma = gamma
        self.current: np.ndarray | None = None
        self.t = 0
        self.ended: list[np.ndarray] = []

    def reset(self) -> None:
        self.current, self.t = None, 0

    def add(self, rewards: dict[str, np.ndarray], over: bool) -> None:
        mean = np.mean([np.asarray(r, dtype=np.float64) for r in rewards.values()], axis=0)
        step = self.gamma**self.t * mean
        self.current = step if self.current is None else self.current + step
        self.t += 1
        if over:
            self.ended.append(self.current)
            self.reset()

    def take(self) -> list[np.ndarray]:
        ended, self.ended = self.ended, []
        return ended


def observed_view(env: NetworkedEnv, returns: EpisodeReturns) -> Any:
    """:func:`view_for` with its raw reward vectors copied into ``returns`` (before
    MOMAland's wrappers normalise them in place)."""
    from pettingzoo.utils.wrappers.base_parallel import BaseParallelWrapper

    class Observed(BaseParallelWrapper):  # type: ignore[misc]
        def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
            returns.reset()
            return self.env.reset(seed=seed, options=options)

        def step(self, actions: dict[str, Any]) -> Any:
            obs, rewards, term, trunc, infos = self.env.step(actions)
            over = any(term.values()) or any(trunc.values())
            returns.add({a: np.array(r, copy=True) for a, r in rewards.items()}, over)
            return obs, rewards, term, trunc, infos

    return Observed(view_for(env))


@contextlib.contextmanager
def momappo_globals(
    momappo: types.ModuleType, args: argparse.Namespace, view: Any, actor: Any, critic: Any,
    on_policy_call: Callable[[Any], None], on_value_call: Callable[[Any], None],
) -> Iterator[None]:  # fmt: skip
    """Set the module globals MOMAPPO's ``__main__`` would set, watch its per-step policy
    and value calls (``on_policy_call(actor_params)``, ``on_value_call(critic_params)``),
    silence its progress bar; restore the module afterwards."""
    names = ("args", "env", "actor", "critic", "vmapped_get_value", "current_timestep", "tqdm")
    namespace = vars(momappo)
    saved = {name: namespace[name] for name in names if name in namespace}
    get_pi = namespace["_ma_get_pi"]
    value = critic.apply
    jitted_value = jax.jit(value)  # as MOMAPPO's __main__ does

    def watched_get_pi(params: Any, obs: Any) -> Any:
        on_policy_call(params)
        return get_pi(params, obs)

    def watched_value(params: Any, global_obs: Any) -> Any:
        on_value_call(params)
        return jitted_value(params, global_obs)

    critic.apply = watched_value
    namespace.update(
        args=args,
        env=view,
        actor=actor,
        critic=critic,
        vmapped_get_value=jax.vmap(value, in_axes=(None, 0)),
        current_timestep=0,
        tqdm=lambda iterable, **kwargs: iterable,
    )
    for name in _TRACED_WITH_GLOBALS:
        namespace[name].clear_cache()
    namespace["_ma_get_pi"] = watched_get_pi
    try:
        yield
    finally:
        namespace["_ma_get_pi"] = get_pi
        for name in _TRACED_WITH_GLOBALS:
            namespace[name].clear_cache()
        for name in names:  # the run's env and networks are not kept alive by the module
            namespace.pop(name, None)
        namespace.update(saved)

