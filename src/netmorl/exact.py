"""Exact objectives, gradients and Pareto-stationarity (docs/method.md, sections 1 and 4).

For a policy θ (``[n, S, A]`` logits, ``π_i(·|s_i) = softmax(θ_i[s_i, :])``) this module
computes, with no sampling (equations of docs/method.md),

    (M.4)  J^m(θ) = E[ Σ_{t<H} γ_m^t (1/n) Σ_i r_i^m(t) ],
    (E.1)  ∇J^m(θ)  by automatic differentiation of (M.4),
    (M.7)  PS(θ) = min_{λ ∈ Δ_M} || Σ_m λ_m ∇J^m(θ) ||²   (with the min-norm λ).

Two evaluators, chosen automatically (``method="auto"``: factorised when the environment
offers one, else enumeration):

* ``"factorised"``: the environment's own, from its hook
  :meth:`~netmorl.envs.NetworkedEnv.exact_evaluator` (a pure ``J(θ)`` and its tables, a
  :class:`~netmorl.envs.base.FactorisedEvaluator`). :class:`~netmorl.envs.RobotPaths` offers
  one: robots move independently given their own actions and the policy is a product, so the
  per-robot marginals propagate forward in time on their own (eq. (E.3)), at a cost
  O(H · n · S · A) per evaluation. A user's environment plugs in its own the same way.
* ``"enumeration"``, for any :class:`~netmorl.envs.NetworkedEnv` whose global MDP is small:
  the distribution over global states is propagated forward under the joint policy. The dense
  transition tensor has ``|S| · |A| · |S|`` entries (``|S| = Π_i S_i`` over valid local states,
  ``|A| = A^n``); above :data:`MAX_ENUMERATION_SIZE` the evaluator refuses with the size.

Everything is float64. JAX defaults to float32, so the computations run inside
``jax.enable_x64(True)``, which switches to float64 for this module's calls only and leaves the
library's global default alone. Rewards are taken at the precision the environment defines them
(``float32``, the :meth:`~netmorl.envs.NetworkedEnv.reward` contract) and then promoted, so that
both evaluators compute the J of the same implemented model, to ~1e-15.

The caller owns the evaluators: :func:`evaluator` builds one for an environment (its
θ-independent tables) and whoever evaluates many θ holds it, as a run holds its compiled
programs; nothing here is cached per environment. The module-level functions
(:func:`objectives`, :func:`gradients`, ...) build an evaluator for the one call. The compiled
code is shared by every evaluator of the same shapes and settings (``jax.jit``'s own cache),
and each evaluator remembers the last θ it evaluated, so asking it for J, ∇J and PS at one θ
costs one evaluation.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, Literal, NamedTuple, overload

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.envs.base import FactorisedEvaluator, NetworkedEnv
from netmorl.mo import min_norm_weights

__all__ = [
    "MAX_ENUMERATION_SIZE",
    "METHODS",
    "Evaluator",
    "ExactResult",
    "enumeration_size",
    "evaluate",
    "evaluator",
    "global_states_and_actions",
    "gradients",
    "objectives",
    "optional_evaluator",
    "pareto_stationarity",
    "supports",
]

#: Largest dense transition tensor ``|S| · |A| · |S|`` that enumeration builds
#: (2^22 entries: 32 MiB of float64; e.g. ``3-3-2`` with one robot per start, epidemic n ≤ 7).
MAX_ENUMERATION_SIZE = 2**22

METHODS: tuple[str, ...] = ("auto", "factorised", "enumeration")

Method = Literal["auto", "factorised", "enumeration"]
ObjectiveFn = Callable[[jax.Array, Any], jax.Array]

# Triples (s, a, s') per call of env.reward while building the enumeration tables.
_REWARD_CHUNK = 2**16


class ExactResult(NamedTuple):
    """Everything exact at one θ (float64).

    Attributes:
        objectives: ``[M]`` J(θ), eq. (M.4).
        gradients: ``[M, n, S, A]`` ∇J(θ), eq. (E.1).
        pareto_stationarity: PS(θ), eq. (M.7).
        weights: ``[M]`` the min-norm λ of eq. (M.7), solving eq. (G.12) on the exact Gram.
    """

    objectives: np.ndarray
    gradients: np.ndarray
    pareto_stationarity: float
    weights: np.ndarray


class Evaluator:
    """An exact evaluator bound to one environment (build it with :func:`evaluator`).

    Attributes:
        method: ``"factorised"`` or ``"enumeration"``.
        objective_fn: pure JAX ``(theta [n, S, A] float64, tables) -> J [M] float64``, eq. (M.4);
            trace and call it under ``jax.enable_x64(True)``. Hashable and static (a frozen
            dataclass of settings, or the environment's own function): it never refers to the
            environment, and equal ones share compiled code.
        tables: pytree of float64 / int arrays, the θ-independent model (made under x64).
        shape: ``(n, S, A)``, the shape θ must have.
        num_objectives: ``M``.
    """

    def __init__(
        self,
        method: str,
        objective_fn: ObjectiveFn,
        tables: Any,
        shape: tuple[int, int, int],
        num_objectives: int,
    ) -> None:
        self.method = method
        self.objective_fn = objective_fn
        self.tables = tables
        self.shape = shape
        self.num_objectives = num_objectives
        # The last θ and its result: the runner asks for PS and then J at the same θ, and
        # exact central MGDA evaluates the θ that the runner has just evaluated.
        self._last: tuple[bytes, ExactResult] | None = None

    def evaluate(self, theta: Any) -> ExactResult:
        """J, ∇J, PS and λ at θ ``[n, S, A]`` in one pass, all float64.

        Raises:
            ValueError: θ of the wrong shape or not finite.
        """
        theta = np.ascontiguousarray(_check_theta(theta, self.shape))
        fingerprint = theta.tobytes()
        if self._last is not None and self._last[0] == fingerprint:
            return self._last[1]
        with jax.enable_x64(True):
            value, jac = _value_and_jacobian(self.objective_fn, jnp.asarray(theta), self.tables)
            value, jac = np.asarray(value, np.float64), np.asarray(jac, np.float64)
            flat = jac.reshape(jac.shape[0], -1)  # [M, D]
            lam = np.asarray(_min_norm(jnp.asarray(flat @ flat.T)), np.float64)
        combined = lam @ flat
        # ||Σ λ_m ∇J^m||² from the combined gradient: cannot come out negative as λᵀGλ can.
        ps = float(combined @ combined)
        result = ExactResult(
            objectives=_frozen(value),
            gradients=_frozen(jac),
            pareto_stationarity=ps,
            weights=_frozen(lam),
        )
        self._last = (fingerprint, result)
        return result

    def objectives(self, theta: Any) -> np.ndarray:
        """Exact ``J^m(θ)`` (eq. (M.4)): θ ``[n, S, A]`` → ``[M]`` float64."""
        return self.evaluate(theta).objectives

    def gradients(self, theta: Any) -> np.ndarray:
        """Exact ``∇_θ J^m(θ)`` (eq. (E.1)): θ ``[n, S, A]`` → ``[M, n, S, A]`` float64."""
        return self.evaluate(theta).gradients

    def pareto_stationarity(self, theta: Any) -> float:
        """Exact ``PS(θ)`` (eq. (M.7)); its min-norm λ is ``evaluate(θ).weights``."""
        return self.evaluate(theta).pareto_stationarity

    def __repr__(self) -> str:
        return f"Evaluator(method={self.method!r}, shape={self.shape})"


@partial(jax.jit, static_argnums=0)
def _value_and_jacobian(
    objective_fn: ObjectiveFn, theta: jax.Array, tables: Any
) -> tuple[jax.Array, jax.Array]:
    """``(J [M], ∇J [M, n, S, A])`` at θ (eqs. (M.4), (E.1)).

    ``objective_fn`` is static and compares by value (a frozen dataclass) or identity, so
    environments of the same shapes and settings share compiled code; the tables are traced
    arguments.
    """

    def with_aux(th: jax.Array) -> tuple[jax.Array, jax.Array]:
        value = objective_fn(th, tables)
        return value, value

    jac, value = jax.jacrev(with_aux, has_aux=True)(theta)
    return value, jac


# Min-norm λ of eq. (M.7) from the [M, M] Gram matrix: compiled once per M for every evaluator.
_min_norm = jax.jit(min_norm_weights)


# ---- public API ----------------------------------------------------------------------------


def enumeration_size(env: NetworkedEnv) -> int:
    """``|S| · |A| · |S|``: entries of the dense global transition tensor of ``env``.

    ``|S| = Π_i S_i`` counts valid local states only (``env.spec.state_counts``), and
    ``|A| = A^n``. A Python int, so it cannot overflow on large environments.
    """
    spec = env.spec
    num_global_states = math.prod(int(c) for c in spec.state_counts)
    num_global_actions = int(spec.num_actions) ** int(spec.n)
    return num_global_states * num_global_actions * num_global_states


def supports(env: Any) -> bool:
    """Whether ``env`` has an exact evaluator (its own factorised one, or small enough to
    enumerate). May call the env's ``exact_evaluator()``; to evaluate too, hold
    :func:`optional_evaluator` instead."""
    if not isinstance(env, NetworkedEnv):
        return False
    return enumeration_size(env) <= MAX_ENUMERATION_SIZE or _own_evaluator(env) is not None


def optional_evaluator(env: Any) -> Evaluator | None:
    """:func:`evaluator` ``(env)`` where ``env`` has an exact evaluator, else None."""
    if not isinstance(env, NetworkedEnv):
        return None
    own = _own_evaluator(env)
    if own is None and enumeration_size(env) > MAX_ENUMERATION_SIZE:
        return None
    return _factorised_evaluator(env, own) if own is not None else _enumeration_evaluator(env)


def evaluator(env: NetworkedEnv, method: Method = "auto") -> Evaluator:
    """A new exact evaluator of ``env``, its tables built now: hold it to evaluate many θ.

    Args:
        env: a :class:`~netmorl.envs.NetworkedEnv`.
        method: ``"auto"`` (the env's own factorised evaluator if it offers one, else
            enumeration), ``"factorised"`` or ``"enumeration"``.

    Raises:
        ValueError: unknown method; the factorised evaluator asked for an env that has none;
            enumeration of an env whose transition tensor exceeds :data:`MAX_ENUMERATION_SIZE`;
            no exact evaluator at all.
    """
    if not isinstance(env, NetworkedEnv):
        raise ValueError(f"exact evaluation needs a NetworkedEnv, got {type(env).__name__}")
    if method not in METHODS:
        raise ValueError(f"unknown exact method {method!r}; choose one of {list(METHODS)}")
    own = _own_evaluator(env) if method != "enumeration" else None
    if own is not None:
        return _factorised_evaluator(env, own)
    if method == "factorised":
        raise ValueError(
            f"{env.env_id or type(env).__name__} offers no factorised evaluator "
            "(its exact_evaluator() returns None); use method='enumeration' or 'auto'"
        )
    if method == "auto" and enumeration_size(env) > MAX_ENUMERATION_SIZE:
        raise ValueError(
            f"{env!r} has no exact evaluator: it is too large to enumerate "
            f"(|S|·|A|·|S| = {_size_text(env)} > {MAX_ENUMERATION_SIZE}) and offers no "
            "factorised one (NetworkedEnv.exact_evaluator returns None)"
        )
    return _enumeration_evaluator(env)


def objectives(env: NetworkedEnv, theta: Any, *, method: Method = "auto") -> np.ndarray:
    """Exact ``J^m(θ)`` (eq. (M.4)): θ ``[n, S, A]`` logits → ``[M]`` float64 (builds the
    evaluator for this call: hold :func:`evaluator` for many θ)."""
    return evaluate(env, theta, method=method).objectives


def gradients(env: NetworkedEnv, theta: Any, *, method: Method = "auto") -> np.ndarray:
    """Exact ``∇_θ J^m(θ)`` (eq. (E.1)): θ ``[n, S, A]`` → ``[M, n, S, A]`` float64 (builds
    the evaluator for this call)."""
    return evaluate(env, theta, method=method).gradients


@overload
def pareto_stationarity(
    env: NetworkedEnv, theta: Any, return_weights: Literal[False] = ..., *, method: Method = ...
) -> float: ...


@overload
def pareto_stationarity(
    env: NetworkedEnv, theta: Any, return_weights: Literal[True], *, method: Method = ...
) -> tuple[float, np.ndarray]: ...


def pareto_stationarity(
    env: NetworkedEnv, theta: Any, return_weights: bool = False, *, method: Method = "auto"
) -> float | tuple[float, np.ndarray]:
    """Exact ``PS(θ) = min_{λ∈Δ_M} ||Σ_m λ_m ∇J^m(θ)||²`` (eq. (M.7)), building the
    evaluator for this call.

    Returns the float PS, or ``(PS, λ [M])`` with the min-norm weights when
    ``return_weights`` is true.
    """
    result = evaluate(env, theta, method=method)
    if return_weights:
        return result.pareto_stationarity, result.weights
    return result.pareto_stationarity


def evaluate(env: NetworkedEnv, theta: Any, *, method: Method = "auto") -> ExactResult:
    """J, ∇J, PS and the min-norm λ at θ ``[n, S, A]`` in one pass (:class:`ExactResult`),
    building the evaluator for this call."""
    return evaluator(env, method).evaluate(theta)


# ---- helpers ---------------------------------------------------------------------------------

def _own_evaluator(env: NetworkedEnv) -> FactorisedEvaluator | None:
    """``env.exact_evaluator()``, called under x64 (its tables float64) and checked."""
    with jax.enable_x64(True):
        own = env.exact_evaluator()
    if own is not None and not isinstance(own, FactorisedEvaluator):
        raise ValueError(
            f"{type(env).__name__}.exact_evaluator() must return a FactorisedEvaluator or "
            f"None, got {type(own).__name__}"
        )
    return own


def _factorised_evaluator(env: NetworkedEnv, own: FactorisedEvaluator) -> Evaluator:
    spec = env.spec
    return Evaluator(
        method="factorised",
        objective_fn=own.objective_fn,
        tables=own.tables,
        shape=(spec.n, spec.num_states, spec.num_actions),
        num_objectives=spec.num_objectives,
    )


def _check_theta(theta: Any, shape: tuple[int, int, int]) -> np.ndarray:
    arr = np.asarray(theta, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"theta must have shape [n, S, A] = {list(shape)}, got {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("theta must be finite, got NaN or infinite logits")
    return arr


def _frozen(value: Any) -> np.ndarray:
    """A read-only float64 copy: cached results are shared between callers."""
    arr = np.array(value, dtype=np.float64)
    arr.flags.writeable = False
    return arr


def _size_text(env: NetworkedEnv) -> str:
    size = enumeration_size(env)
    return f"{size:.3e}" if size >= 10**6 else str(size)


def _discounted_sum(per_step: jax.Array, gamma: jax.Array) -> jax.Array:
    """``Σ_t γ_m^t r_t^m``: per_step ``[H, M]``, gamma ``[M]`` → ``[M]``."""
    powers = gamma[None, :] ** jnp.arange(per_step.shape[0], dtype=gamma.dtype)[:, None]
    return jnp.sum(per_step * powers, axis=0)


# ---- enumeration evaluator: any small networked MDP ------------------------------------------


def _enumeration_evaluator(env: NetworkedEnv) -> Evaluator:
    """Forward recursion over the distribution on global states (docs/method.md eq. (E.2))."""
    spec = env.spec
    global_states, global_actions = global_states_and_actions(env)
    initial = _global_initial(env, global_states)
    transition = _global_transitions(env, global_states, global_actions)
    rewards = _expected_rewards(env, global_states, global_actions, transition)
    with jax.enable_x64(True):
        tables = {
            "initial": jnp.asarray(initial),  # [G]
            "transition": jnp.asarray(transition),  # [G, GA, G]
            "rewards": jnp.asarray(rewards),  # [G, GA, M]
            "states": jnp.asarray(global_states, jnp.int32),  # [G, n]
            "actions": jnp.asarray(global_actions, jnp.int32),  # [GA, n]
            "gamma": jnp.asarray(spec.gamma, jnp.float64),
        }
    return Evaluator(
        method="enumeration",
        objective_fn=_EnumerationObjective(spec.horizon),
        tables=tables,
        shape=(spec.n, spec.num_states, spec.num_actions),
        num_objectives=spec.num_objectives,
    )


def global_states_and_actions(env: NetworkedEnv) -> tuple[np.ndarray, np.ndarray]:
    """``([G, n], [GA, n])``: every valid global state and every global action, row-major.

    Raises:
        ValueError: the dense transition tensor would exceed :data:`MAX_ENUMERATION_SIZE`.
    """
    size = enumeration_size(env)
    if size > MAX_ENUMERATION_SIZE:
        raise ValueError(
            f"{env!r} is too large to enumerate: its transition tensor |S|·|A|·|S| has "
            f"{_size_text(env)} entries, the limit is {MAX_ENUMERATION_SIZE}"
        )
    spec = env.spec
    counts = tuple(int(c) for c in spec.state_counts)
    states = np.stack(np.unravel_index(np.arange(math.prod(counts)), counts), axis=-1)
    action_counts = (spec.num_actions,) * spec.n
    actions = np.stack(
        np.unravel_index(np.arange(math.prod(action_counts)), action_counts), axis=-1
    )
    return states, actions


def _global_initial(env: NetworkedEnv, global_states: np.ndarray) -> np.ndarray:
    """``[G]`` product initial distribution ``ρ(s) = Π_i ρ_i(s_i)`` on valid global states."""
    rho = np.asarray(env.initial_distribution(), np.float64)  # [n, S]
    agents = np.arange(env.spec.n)
    initial = np.prod(rho[agents[None, :], global_states], axis=1)
    if not np.isclose(initial.sum(), 1.0, atol=1e-6):
        raise ValueError(
            f"the initial distribution of {env!r} puts mass {1.0 - initial.sum():.3g} on "
            "padding states (beyond spec.state_counts)"
        )
    return initial / initial.sum()


def _global_transitions(
    env: NetworkedEnv, global_states: np.ndarray, global_actions: np.ndarray
) -> np.ndarray:
    """``[G, GA, G]`` dense ``P(s'|s, a) = Π_i P_i(s'_i | s, a)`` on valid global states.

    Rows are renormalised in float64: float32 transition probabilities sum to 1 only to ~1e-7.
    """
    num_states, num_actions = len(global_states), len(global_actions)
    s = np.repeat(global_states, num_actions, axis=0)  # [G·GA, n]
    a = np.tile(global_actions, (num_states, 1))  # [G·GA, n]
    probs = jax.jit(env.transition_probs)(jnp.asarray(s, jnp.int32), jnp.asarray(a, jnp.int32))
    # [G, GA, n, S]
    local = np.asarray(probs, np.float64).reshape(num_states, num_actions, env.spec.n, -1)
    transition = np.ones((num_states, num_actions, num_states))
    for i in range(env.spec.n):
        transition *= local[:, :, i, global_states[:, i]]
    mass = transition.sum(axis=2)
    if np.any(np.abs(mass - 1.0) > 1e-5):
        raise ValueError(
            f"transition_probs of {env!r} leaks mass {np.max(np.abs(mass - 1.0)):.3g} to "
            "padding states (beyond spec.state_counts) or is not normalised"
        )
    return transition / mass[:, :, None]


def _expected_rewards(
    env: NetworkedEnv,
    global_states: np.ndarray,
    global_actions: np.ndarray,
    transition: np.ndarray,
    per_agent: bool = False,
) -> np.ndarray:
    """``[G, GA, M]`` ``R(s, a) = Σ_{s'} P(s'|s,a) (1/n) Σ_i r_i(s, a, s')``, or with
    ``per_agent`` ``[G, GA, n, M]`` each agent's ``R_i(s, a) = Σ_{s'} P(s'|s,a) r_i(s, a, s')``.

    ``env.reward`` is evaluated only on the triples with ``P(s'|s,a) > 0`` (one per (s, a)
    for deterministic environments), in fixed-size chunks so that it compiles once.
    """
    s_idx, a_idx, next_idx = np.nonzero(transition)
    reward_fn = jax.jit(env.reward)
    num = len(s_idx)
    shape = (env.spec.n, env.spec.num_objectives) if per_agent else (env.spec.num_objectives,)
    mean_reward = np.zeros((num, *shape))
    for start in range(0, num, _REWARD_CHUNK):
        rows = np.arange(start, start + _REWARD_CHUNK).clip(max=num - 1)  # pad with the last
        r = reward_fn(
            jnp.asarray(global_states[s_idx[rows]], jnp.int32),
            jnp.asarray(global_actions[a_idx[rows]], jnp.int32),
            jnp.asarray(global_states[next_idx[rows]], jnp.int32),
        )  # [chunk, n, M]
        r = np.asarray(r, np.float64)
        if not per_agent:
            r = r.mean(axis=1)
        stop = min(start + _REWARD_CHUNK, num)
        mean_reward[start:stop] = r[: stop - start]
    if not np.all(np.isfinite(mean_reward)):
        raise ValueError(f"reward of {env!r} returned NaN or infinite values")
    prob = transition[s_idx, a_idx, next_idx].reshape(-1, *([1] * len(shape)))
    expected = np.zeros((transition.shape[0] * transition.shape[1], *shape))
    np.add.at(expected, s_idx * transition.shape[1] + a_idx, prob * mean_reward)
    return expected.reshape(transition.shape[0], transition.shape[1], *shape)


@dataclass(frozen=True)
class _EnumerationObjective:
    """J(θ) by forward recursion on the global state distribution (eq. (E.2)).

    ``π(a|s) = Π_i π_i(a_i|s_i)``; ``P_θ(s, s') = Σ_a π(a|s) P(s'|s,a)``;
    ``r_θ(s) = Σ_a π(a|s) R(s,a)``; ``d_0 = ρ``, ``d_{t+1} = d_t P_θ``;
    ``J^m = Σ_{t<H} γ_m^t ⟨d_t, r_θ^m⟩``. Cost O(|S|² |A|) once per θ, then O(H |S|²).
    """

    horizon: int

    def __call__(self, theta: jax.Array, tables: Any) -> jax.Array:
        n = theta.shape[0]
        log_probs = jax.nn.log_softmax(theta, axis=-1)  # [n, S, A]
        agents = jnp.arange(n)
        per_agent = log_probs[
            agents[None, None, :], tables["states"][:, None, :], tables["actions"][None, :, :]
        ]  # [G, GA, n]
        joint = jnp.exp(jnp.sum(per_agent, axis=-1))  # [G, GA]
        moves = jnp.einsum("sa,sat->st", joint, tables["transition"])  # [G, G]
        reward = jnp.einsum("sa,sam->sm", joint, tables["rewards"])  # [G, M]

        def one_step(dist: jax.Array, _: None) -> tuple[jax.Array, jax.Array]:
            return dist @ moves, dist @ reward

        _, per_step = jax.lax.scan(one_step, tables["initial"], None, length=self.horizon)
        return _discounted_sum(per_step, tables["gamma"])

