"""Neural GT-MOAC: learned κ-ball critics and actors over observations (docs/neural.md).

GT-MOAC with its fixed one-hot features replaced by networks; every other part of the method
stays. It runs on any :class:`~netmorl.envs.observed.ObservedEnv` (float observations
``obs [B, n, d]``, Discrete or Box actions). One iteration:

1. **Rollout** ``B`` episodes of ``H`` steps (one ``lax.scan``: observe, act, step).
2. **Truncated reward** (N.1): ``r̄_i^m(t) = (1/n) Σ_{j ∈ N_i^{κ_r}} r_j^m(t)``.
3. **Critic** (N.2)–(N.5): ``Q̂_i^m(o_{N_i^κ}, a_i, t)``, a permutation-invariant network over
   agent i's κ-ball ``h_i = ψ(o_i) ⊕ ρ(Σ_{j ∈ N_i^κ, j ≠ i} ϕ(o_j, hop(i, j)))``, one head per
   objective, fitted to λ-returns whose bootstrap averages the agent's own next action under
   its policy (expected SARSA).
4. **Actor gradients** (N.6): ``g^m = (1/B) Σ_{b,t,i} γ_m^t (Q̂_i^m − b_i^m) ∇_θ log π(a_i|o_i)``
   over the shared parameters, ``b_i^m = E_{a~π} Q̂_i^m``.
5. **Pareto weights** (N.7): min-norm weights of ``G_{mm'} = ⟨g^m, g^{m'}⟩`` (central, by
   consensus over the interaction graph, or fixed), with momentum.
6. **Actor step** (N.8): Adam (or a plain step) on ``Σ_m λ_m g^m``; with ``target_update < 1``
   a Polyak-averaged target critic gives the bootstrap values (N.5a).

Parameters are shared by all agents (their number does not depend on n unless an agent
embedding is asked for). The pure pieces: :func:`learner` gives ``init``, ``act(params, obs,
key)`` and ``learn(state, rollout, key)`` for a spec alone (a host-side simulator trains with
them); :func:`init` / :func:`bind` are the registry's protocol; :func:`tabulate` turns the
actor into ``[n, S, A]`` logits for the exact evaluator of a finite environment.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from netmorl.algos import neural_nets as nets
from netmorl.algos import runner
from netmorl.algos.communication import communication
from netmorl.algos.neural_ops import (
    actor_outputs,
    auto_reward_scale,
    batch_entropy,
    check_reward_scale,
    lambda_returns,
    merge_steps,
    objective_preference,
    objective_scale,
    policy_surrogate,
    polyak,
)
from netmorl.algos.registry import Algorithm, Update, check_int, check_preference, is_real
from netmorl.algos.split_gram import split_gram_weights
from netmorl.algos.truncated_reward import truncated_rewards
from netmorl.algos.weighting import (
    consensus_average,
    consensus_error,
    metropolis_weights,
    pareto_weights,
)
from netmorl.config import check_choices, documented
from netmorl.envs.observed import ObservedSpec, Rollout, rollout
from netmorl.mo import min_norm_weights
from netmorl.rollout import discounted_returns

__all__ = [
    "ALGORITHM", "PRESETS", "Config", "CriticRows", "Learner", "State", "Tables",
    "actor_outputs", "auto_reward_scale", "bind", "communication_counts", "critic_inputs", "init",
    "lambda_returns", "learner", "make_tables", "make_train", "make_train_seeds",
    "make_update", "merge_steps", "parameter_count", "policy_surrogate", "polyak", "preset",
    "rollout", "tabulate", "train",
]

Metrics = dict[str, Any]


# ---- config ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Config:
    """Neural GT-MOAC hyper-parameters (docs/neural.md; the module docstring has the steps)."""

    kappa: int = documented(
        1, "κ, critic neighbourhood radius: agent i's critic sees o_{N_i^κ} (N.2)."
    )
    reward_hop: int | None = documented(
        None, "κ_r, reward neighbourhood radius of r̄_i (N.1); None means κ_r = κ."
    )
    batch_size: int = documented(16, "B, episodes sampled per iteration.")
    hidden: int = documented(64, "Width of every hidden layer of the actor and the critic.")
    agent_embedding: int = documented(
        0, "Width of a learned per-agent embedding appended to the actor's and critic's input "
        "(0: none, the parameter count then does not depend on n).",
    )
    time_input: Literal["one-hot", "fraction", "none"] = documented(
        "one-hot", "How the critic sees the step t (finite horizon: Q depends on t): a one-hot "
        "of t, t/H, or not at all.",
    )
    init_log_std: float = documented(
        0.0, "log σ₀, the initial log-std of every action entry of a Box actor (N.0g): the "
        "first policy is N(0, σ₀² I); ignored for Discrete actions.")
    critic_lr: float = documented(3e-3, "Adam step of the critic.")
    critic_init: Literal["lecun", "zero"] = documented(
        "lecun", "The critic head's initial weights: LeCun normal, or zero (Q̂ ≡ 0 at first).")
    actor_lr: float = documented(1e-2, "Step of the actor (Adam's, or the plain step's).")
    actor_optimizer: Literal["adam", "sgd"] = documented(
        "adam", "The actor step (N.8): Adam, or a plain gradient step of the clipped direction "
        "(which keeps the min-norm direction, a common ascent direction of every objective).",
    )
    critic_passes: int = documented(8, "Critic Adam steps on each iteration's batch (≥ 1).")
    td_lambda: float = documented(
        0.8, "λ ∈ [0, 1] of the λ-return targets (N.4): 0 is expected SARSA(0), 1 Monte Carlo."
    )
    max_grad_norm: float = documented(1.0, "Global-norm clip of each optimiser step's input.")
    target_update: float = documented(
        1.0, "τ ∈ (0, 1], Polyak step of the target critic that gives the bootstrap values "
        "(N.5a); 1 means no separate target network (the critic at the iteration's start).",
    )
    baseline: bool = documented(
        True, "Subtract the state baseline b = E_{a~π} Q̂ in the actor gradient (N.6)."
    )
    lambda_mode: Literal["central", "consensus", "fixed"] = documented(
        "central", "How the Pareto weights λ are found (N.7)."
    )
    gram: Literal["batch", "split"] = documented(
        "batch", "The Gram matrix of the min-norm weights (N.7): ``batch`` from the batch's "
        "gradients; ``split`` ⟨g_A^m, g_B^m'⟩ of the batch's two halves (N.7s; central λ only)."
    )
    entropy_coef: float = documented(
        0.0, "β ≥ 0, weight of the entropy bonus β ρ^t ∇H̄ added to the actor's direction "
        "(N.8e) at iteration t; 0 is none."
    )
    entropy_decay: float = documented(
        1.0, "ρ ∈ (0, 1], per-iteration factor of the entropy bonus's weight β ρ^t (N.8e); 1 "
        "keeps it constant."
    )
    lambda_momentum: float = documented(
        0.1, "η_λ ∈ (0, 1], momentum of the min-norm weights (1 is plain MGDA)."
    )
    consensus_rounds: int = documented(
        10, "K, Metropolis averaging rounds of the gradients per iteration (consensus mode)."
    )
    preference: tuple[float, ...] | None = documented(
        None, "Preference for fixed mode, one non-negative weight per objective (normalised); "
        "None is uniform.",
        implies={"lambda_mode": "fixed"},
    )
    fusion_emitters: Literal["auto", "mlir"] = documented(
        "auto", "XLA:CPU fusion emitters of the compiled programs: the runner's rule (LLVM-IR "
        "up to 2^16 agent-steps per iteration, quicker to compile) or XLA's MLIR ones (faster "
        "iterations on a CPU; equal to float32 rounding): docs/neural.md, Speed.",
    )
    reward_scale: tuple[float, ...] | Literal["auto"] | None = documented(
        None, "Per-objective factors c_m of the rewards the critic and the actor learn from "
        "(N.0), for objectives in very different units; \"auto\": c_m = 1/σ_m, σ_m the standard "
        "deviation of objective m's rewards in the first iteration's batch, held for the run "
        "(N.0a). J and every reported objective stay in the environment's units. None is 1 "
        "for every objective.",
    )

    def __post_init__(self) -> None:
        for name in ("kappa", "agent_embedding", "consensus_rounds"):
            check_int(name, getattr(self, name), minimum=0)
        for name in ("batch_size", "hidden", "critic_passes"):
            check_int(name, getattr(self, name), minimum=1)
        if self.reward_hop is not None:
            check_int("reward_hop", self.reward_hop, minimum=0)
        for name in ("critic_lr", "actor_lr", "max_grad_norm"):
            value = getattr(self, name)
            if not is_real(value) or not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not is_real(self.init_log_std) or not np.isfinite(self.init_log_std):
            raise ValueError(f"init_log_std must be a finite number, got {self.init_log_std!r}")
        if not is_real(self.td_lambda) or not 0.0 <= self.td_lambda <= 1.0:
            raise ValueError(f"td_lambda must lie in [0, 1], got {self.td_lambda!r}")
        for name in ("target_update", "lambda_momentum", "entropy_decay"):
            value = getattr(self, name)
            if not is_real(value) or not 0.0 < value <= 1.0:
                raise ValueError(f"{name} must lie in (0, 1], got {value!r}")
        beta = self.entropy_coef
        if not is_real(beta) or not (np.isfinite(beta) and beta >= 0):
            raise ValueError(f"entropy_coef must be a finite number >= 0, got {beta!r}")
        if not isinstance(self.baseline, bool):
            raise ValueError(f"baseline must be a bool, got {self.baseline!r}")
        check_choices(self)  # time_input, actor_optimizer, gram, lambda_mode, emitters
        if self.gram == "split" and (self.lambda_mode != "central" or self.batch_size < 2):
            raise ValueError(f"gram 'split' needs lambda_mode 'central' and batch_size >= 2, "
                             f"got {self.lambda_mode!r} and {self.batch_size}")
        check_preference(self.preference)
        check_reward_scale(self.reward_scale)

    @property
    def reward_radius(self) -> int:
        """κ_r, with None resolved to κ."""
        return self.kappa if self.reward_hop is None else self.reward_hop


#: Named configurations (docs/neural.md, Presets): ``default``; ``fitted``, its critic fitted
#: from Q̂ ≡ 0 at 1e-2; ``exact-check``, the exact check's, and ``exact-check-slow-critic`` its
#: first form; ``independent`` κ = κ_r = 0; ``scalarized`` fixed λ; ``fast`` for CPUs (Speed).
PRESETS: dict[str, Config] = {
    "default": Config(),
    "fitted": Config(critic_init="zero", critic_lr=0.01),
    "fast": Config(hidden=32, critic_passes=2, fusion_emitters="mlir"),
    "exact-check": Config(agent_embedding=8, hidden=32, critic_passes=8, critic_lr=0.01,
                          critic_init="zero"),
    "exact-check-slow-critic": Config(agent_embedding=8, hidden=32, critic_passes=4),
    "independent": Config(kappa=0, reward_hop=0),
    "scalarized": Config(lambda_mode="fixed"),
}


# ---- state -----------------------------------------------------------------------------------
class State(NamedTuple):
    """Learner state: parameter pytrees and their optimiser states, λ ``[n, M]``, the step,
    the target critic's parameters (None unless ``target_update < 1``) and the ``[M]``
    factors of ``reward_scale="auto"`` (N.0a; None otherwise, ones before the first batch)."""

    actor: Any
    critic: Any
    actor_opt: Any
    critic_opt: Any
    lam: jax.Array
    step: jax.Array
    target_critic: Any = None
    reward_scale: Any = None


class Tables(NamedTuple):
    """Static arrays the update reads (arguments of compiled code, not constants in it).

    Attributes:
        others: ``[n, K−1]`` the members of ``N_i^κ`` other than i (padding repeats i);
            others_mask: ``[n, K−1]`` real members; hops: ``[n, K−1]`` int32 ``hop(i, j)``.
        reward_index, reward_mask: ``[n, K_r]`` padded ``N_i^{κ_r}`` (N.1).
        neighbours, weights: ``[n, K_1]`` Metropolis weights (consensus mode).
        preference: ``[M]`` the fixed-mode λ.
    """

    others: jax.Array
    others_mask: jax.Array
    hops: jax.Array
    reward_index: jax.Array
    reward_mask: jax.Array
    neighbours: jax.Array
    weights: jax.Array
    preference: jax.Array


def make_tables(spec: ObservedSpec, cfg: Config) -> Tables:
    """The :class:`Tables` of ``spec`` under ``cfg`` (κ and κ_r past the graph's diameter
    refused, as for the tabular GT-MOAC)."""
    spec.graph.check_radius("this environment", kappa=cfg.kappa, reward_hop=cfg.reward_radius)
    others, mask, hops = nets.hop_distances(spec.graph, cfg.kappa)
    reward = spec.graph.neighbourhoods(cfg.reward_radius)
    neighbours, weights = metropolis_weights(spec.graph)
    return Tables(
        others=jnp.asarray(others), others_mask=jnp.asarray(mask), hops=jnp.asarray(hops),
        reward_index=jnp.asarray(reward.index), reward_mask=jnp.asarray(reward.mask),
        neighbours=jnp.asarray(neighbours), weights=jnp.asarray(weights, jnp.float32),
        preference=jnp.asarray(objective_preference(spec, cfg.preference), jnp.float32),
    )


# ---- the learner for one spec ------------------------------------------------------------------
class CriticRows(NamedTuple):
    """The critic's inputs for ``R`` rows (steps of episodes merged, :func:`merge_steps`),
    built once per iteration and read by every critic pass: ``own [R, n, d]``, ``others
    [R, n, K−1, d]`` (the κ-ball gathered, N.2) and ``time [R, n, T]`` (τ(t))."""

    own: jax.Array
    others: jax.Array
    time: jax.Array


class Learner(NamedTuple):
    """The pure pieces for one :class:`ObservedSpec` and config (:func:`learner`).

    Attributes:
        init: ``init(key) -> State``.
        act: ``act(actor_params, obs [B, n, d], key) -> actions`` (``[B, n]`` int32 or
            ``[B, n, k]`` float32, the policy's draws; a box env receives them clipped).
        learn: ``learn(state, rollout, key) -> (state, metrics)``: steps 2–6 on a
            :class:`~netmorl.envs.observed.Rollout`.
        learn_with: ``learn_with(tables, state, rollout, key)``, the same with the tables as
            an argument (what compiled loops call).
        tables: the :class:`Tables` ``learn`` closes over.
        actor, critic: the two modules.
    """

    init: Callable[[jax.Array], State]
    act: Callable[[Any, jax.Array, jax.Array], jax.Array]
    learn: Callable[[State, Rollout, jax.Array], tuple[State, Metrics]]
    learn_with: Callable[[Tables, State, Rollout, jax.Array], tuple[State, Metrics]]
    tables: Tables
    actor: nets.Actor
    critic: nets.Critic


def critic_inputs(tables: Tables, obs: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array,
                                                           jax.Array]:
    """Gather the κ-ball: ``obs [..., n, d]`` → ``(own [..., n, d], others [..., n, K−1, d],
    hops [n, K−1], mask [n, K−1])`` (N.2); the index and mask are the only graph input."""
    return obs, jnp.take(obs, tables.others, axis=-2), tables.hops, tables.others_mask


def learner(spec: ObservedSpec, cfg: Config) -> Learner:
    """The neural GT-MOAC :class:`Learner` of ``spec`` under ``cfg`` (every piece pure)."""
    if not isinstance(cfg, Config):
        raise ValueError(f"cfg must be a neural.Config, got {type(cfg).__name__}")
    objective_preference(spec, cfg.preference)
    scale, auto = objective_scale(spec, cfg.reward_scale), cfg.reward_scale == "auto"
    n, m, horizon = spec.n, spec.num_objectives, spec.horizon
    space = spec.action_space
    discrete = space.is_discrete
    actor = nets.Actor(cfg.hidden, n, cfg.agent_embedding, discrete, space.size,
                       cfg.init_log_std)
    critic = nets.Critic(cfg.hidden, n, cfg.agent_embedding, cfg.kappa, m, discrete,
                         space.size, cfg.critic_init == "zero")
    gamma = jnp.asarray(spec.gamma, jnp.float32)
    tx_actor = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                           optax.adam(cfg.actor_lr) if cfg.actor_optimizer == "adam" else
                           optax.sgd(cfg.actor_lr))
    tx_critic = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                            optax.adam(cfg.critic_lr))
    tables = make_tables(spec, cfg)
    agents = jnp.arange(n)

    def init_state(key: jax.Array) -> State:
        actor_key, critic_key = jax.random.split(key)
        obs = jnp.zeros((1, n, spec.obs_dim), jnp.float32)
        own, others, hops, mask = critic_inputs(tables, obs)
        time = nets.time_code(jnp.zeros((1, n), jnp.int32), horizon, cfg.time_input)
        action = None if discrete else jnp.zeros((1, n, space.size), jnp.float32)
        actor_params = actor.init(actor_key, obs, agents)
        critic_params = critic.init(critic_key, own, others, hops, mask, time, agents, action)
        lam0 = (objective_preference(spec, cfg.preference) if cfg.lambda_mode == "fixed"
                else np.full(m, 1.0 / m))
        return State(actor_params, critic_params, tx_actor.init(actor_params),
                     tx_critic.init(critic_params),
                     jnp.broadcast_to(jnp.asarray(lam0, jnp.float32), (n, m)),
                     jnp.zeros((), jnp.int32),
                     critic_params if cfg.target_update < 1.0 else None,
                     jnp.ones(m, jnp.float32) if auto else None)

    def act(actor_params: Any, obs: jax.Array, key: jax.Array) -> jax.Array:
        dist = nets.distribution(actor_outputs(actor, actor_params, obs, agents), discrete)
        draws = dist.sample(seed=key)  # [R, n(, k)]: the draws of [..., n(, k)] in order
        draws = draws.reshape(*obs.shape[:-1], *draws.shape[2:])
        return draws.astype(jnp.int32) if discrete else draws.astype(jnp.float32)

    def critic_rows(tab: Tables, obs: jax.Array, t: jax.Array) -> CriticRows:
        """The critic's inputs of ``obs [..., n, d]`` at steps ``t [...]``, the leading axes
        merged into ``R`` rows (:func:`merge_steps`): the κ-ball gathered once (N.2)."""
        own, others, _, _ = critic_inputs(tab, merge_steps(obs, 2))
        time = nets.time_code(jnp.broadcast_to(t.reshape(-1, 1), own.shape[:-1]), horizon,
                              cfg.time_input)
        return CriticRows(own, others, time)

    def q_rows(tab: Tables, params: Any, rows: CriticRows, action: jax.Array | None
               ) -> jax.Array:
        """``Q̂`` on ``rows``: ``[R, n, M, A]`` (discrete) or ``[R, n, M]`` at ``action
        [R, n, k]`` (box)."""
        return nets.apply(critic, params, rows.own, rows.others, tab.hops, tab.others_mask,
                          rows.time, agents, action)

    def policy_mean(tab: Tables, params: Any, rows: CriticRows, policy: jax.Array
                    ) -> jax.Array:
        """``E_{a~π} Q̂(o_N, a)`` ``[R, n, M]`` (N.5): under the policy's probabilities
        ``[R, n, A]`` (discrete) or at one draw ``a' [R, n, k]`` per row (box)."""
        if discrete:
            return jnp.einsum("rnma,rna->rnm", q_rows(tab, params, rows, None), policy)
        return q_rows(tab, params, rows, policy)

    def taken_and_mean(tab: Tables, params: Any, rows: CriticRows, actions: jax.Array,
                       policy: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(Q̂(o_N, a_taken), E_{a~π} Q̂(o_N, a))``, each ``[R, n, M]``; discrete: from one
        evaluation of the critic."""
        if discrete:
            q = q_rows(tab, params, rows, None)  # [R, n, M, A]
            return nets.at_action(q, actions), jnp.einsum("rnma,rna->rnm", q, policy)
        return q_rows(tab, params, rows, actions), policy_mean(tab, params, rows, policy)

    def learn_with(tab: Tables, state: State, batch: Rollout, key: jax.Array
                   ) -> tuple[State, Metrics]:
        obs = jnp.asarray(batch.obs, jnp.float32)
        batch_size = obs.shape[1]
        fit_rows = horizon * batch_size  # rows of t = 0 … H−1 (the rows are step-major)
        trail = 1 if discrete else 2
        actions = merge_steps(batch.actions, trail)  # [H·B, n(, k)]
        steps_t = jnp.broadcast_to(jnp.arange(horizon + 1)[:, None], obs.shape[:2])
        rows = critic_rows(tab, obs[:-1], steps_t[:-1])  # t = 0 … H−1, gathered once
        # (N.0): the rewards learnt from, c_m r_i^m (J_sample below stays in the env's units);
        # (N.0a): "auto" fixes c from the first batch (step 0) and holds it.
        factors = (jnp.where(state.step == 0, auto_reward_scale(batch.rewards, batch.alive),
                             state.reward_scale) if auto else
                   None if scale is None else jnp.asarray(scale))
        learnt = batch.rewards if factors is None else batch.rewards * factors
        rewards_bar = truncated_rewards(learnt, tab.reward_index, tab.reward_mask)
        value_key, advantage_key = jax.random.split(key)
        # π(·|o) of the iteration's actor: the expected-SARSA values (N.5) and the baseline.
        if discrete:
            probs = jax.nn.softmax(actor_outputs(actor, state.actor, obs[:-1], agents), -1)
            next_policy = probs[batch_size:]
        else:
            next_policy = merge_steps(act(state.actor, obs, value_key), 2)[
                batch_size:fit_rows]
        # Targets from the parameters at the iteration's start (or the target critic's, N.5a),
        # held during the passes; only V_1 … V_{H−1} enter them (V_H = 0), so only those rows
        # are evaluated.
        bootstrap = state.critic if state.target_critic is None else state.target_critic
        next_rows = jax.tree_util.tree_map(lambda x: x[batch_size:], rows)
        inner = policy_mean(tab, bootstrap, next_rows, next_policy)
        inner = inner.reshape(horizon - 1, batch_size, n, m)
        edge = jnp.zeros((1, batch_size, n, m), inner.dtype)
        values = jnp.concatenate([edge, inner, edge], axis=0)  # [H + 1, B, n, M]
        targets = jax.lax.stop_gradient(
            lambda_returns(rewards_bar, values, gamma, cfg.td_lambda)).reshape(fit_rows, n, m)

        def critic_loss(params: Any) -> tuple[jax.Array, jax.Array]:
            q = q_rows(tab, params, rows, None if discrete else actions)
            if discrete:
                q = nets.at_action(q, actions)
            err = q - targets
            return jnp.mean(err**2), jnp.sqrt(jnp.mean(err**2, axis=(0, 1)))

        def critic_pass(carry: tuple[Any, Any], _: Any) -> tuple[tuple[Any, Any], jax.Array]:
            params, opt = carry
            (_, rms), grads = jax.value_and_grad(critic_loss, has_aux=True)(params)
            updates, opt = tx_critic.update(grads, opt, params)
            return (optax.apply_updates(params, updates), opt), rms

        (critic_params, critic_opt), rms = jax.lax.scan(
            critic_pass, (state.critic, state.critic_opt), None, length=cfg.critic_passes)
        policy = probs if discrete else merge_steps(
            act(state.actor, obs[:-1], advantage_key), 2)
        taken, mean = taken_and_mean(tab, critic_params, rows, actions, policy)
        advantage = (taken - mean if cfg.baseline else taken).reshape(horizon, batch_size, n, m)
        discount = gamma[None, :] ** jnp.arange(horizon)[:, None]  # [H, M]
        alive = jnp.asarray(batch.alive, jnp.float32)[..., None]
        coef = jax.lax.stop_gradient(advantage * discount[:, None, None, :] * alive)
        lam, direction, ps, lam_central = _pareto_direction(tab, state, obs[:-1],
                                                            batch.actions, coef)
        if cfg.entropy_coef > 0:  # (N.8e): + β ∇_θ H̄
            bonus = jax.grad(lambda p: batch_entropy(nets.distribution(
                actor_outputs(actor, p, obs[:-1], agents), discrete).entropy(),
                merge_steps(alive[..., 0], 1), batch_size))(state.actor)
            beta = cfg.entropy_coef * cfg.entropy_decay ** state.step.astype(jnp.float32)
            direction = jax.tree_util.tree_map(lambda d, e: d + beta * e, direction, bonus)
        updates, actor_opt = tx_actor.update(jax.tree_util.tree_map(jnp.negative, direction),
                                             state.actor_opt, state.actor)
        actor_params = optax.apply_updates(state.actor, updates)
        lam_mean = lam.mean(axis=0)
        metrics = {
            "J_sample": discounted_returns(batch.rewards.mean(axis=-2), gamma).mean(axis=0),
            "ps_sample": ps,
            "lambda": lam_mean,
            "lambda_disagreement": jnp.max(jnp.abs(lam - lam_mean)),
            "lambda_consensus_error": consensus_error(lam, state.lam, lam_central, cfg),
            "td_error": rms[-1],
            "agent_steps": jnp.asarray(batch_size * horizon * n, jnp.int32),
            **({"reward_scale": factors} if auto else {}),
        }
        target = (None if state.target_critic is None else
                  polyak(state.target_critic, critic_params, cfg.target_update))
        return State(actor_params, critic_params, actor_opt, critic_opt, lam,
                     state.step + 1, target, factors if auto else None), metrics

    def _pareto_direction(tab: Tables, state: State, obs: jax.Array, actions: jax.Array,
                          coef: jax.Array) -> tuple[jax.Array, Any, jax.Array, jax.Array]:
        """``(λ [n, M], Σ λ g as a params pytree, ps_sample, λ̂ central)`` (N.7), (N.8)."""
        flat0, unravel = ravel_pytree(state.actor)

        def surrogate(flat: jax.Array, o: jax.Array, a: jax.Array, c: jax.Array,
                      who: jax.Array = agents) -> jax.Array:
            return policy_surrogate(actor, discrete, unravel(flat), o, a, c, who)

        if cfg.lambda_mode != "consensus":
            grads = jax.jacrev(surrogate)(flat0, obs, actions, coef)  # [M, P]
            if cfg.gram == "split":  # (N.7s): the halves' gradients, each its half's mean
                half = obs.shape[1] // 2
                half_a, half_b = (jax.jacrev(surrogate)(flat0, obs[:, part], actions[:, part],
                                                        coef[:, part])
                                  for part in (slice(0, half), slice(half, 2 * half)))
                lam, ps, lam_central = split_gram_weights(half_a, half_b, state.lam,
                                                          cfg.lambda_momentum)
                return lam, unravel(lam[0] @ grads), ps, lam_central
            lam, ps, lam_central = pareto_weights(grads[:, None, :, None], state.lam, cfg,
                                                  None, tab.preference)
            return lam, unravel(lam[0] @ grads), ps, lam_central
        # Each agent's share g_i^m of the shared gradient, then K rounds of averaging of
        # n·g_i: agent i holds an estimate of g^m = Σ_i g_i^m and solves its own M×M problem.
        per_agent = jax.vmap(
            lambda o, a, c, i: jax.jacrev(surrogate)(flat0, o[:, :, None], a[:, :, None],
                                                     c[:, :, None], i[None]),
            in_axes=(2, 2, 2, 0))
        shares = per_agent(obs, actions, coef, jnp.arange(n))  # [n, M, P]
        _, ps, lam_central = pareto_weights(shares.sum(0)[:, None, :, None], state.lam,
                                            dataclasses.replace(cfg, lambda_mode="central"))
        held = consensus_average(n * shares, tab.neighbours, tab.weights, cfg.consensus_rounds)
        lam_hat = jax.vmap(lambda g: min_norm_weights(g @ g.T))(held)
        eta = cfg.lambda_momentum
        lam = (1.0 - eta) * state.lam + eta * lam_hat
        return lam, unravel(jnp.einsum("nm,nmp->p", lam, shares)), ps, lam_central

    def learn(state: State, batch: Rollout, key: jax.Array) -> tuple[State, Metrics]:
        return learn_with(tables, state, batch, key)

    return Learner(init_state, act, learn, learn_with, tables, actor, critic)


# ---- the registry's protocol ----------------------------------------------------------------
def init(key: jax.Array, env: Any, cfg: Config) -> State:
    """The initial :class:`State` on ``env`` (an ObservedEnv): network parameters from
    ``key``, uniform (discrete) or unit-scale (box) policy, λ uniform (or the preference)."""
    return learner(env.observed_spec, cfg).init(key)


def bind(env: Any, cfg: Config) -> Update:
    """One iteration on ``env``: rollout (:func:`rollout`) then ``learn``; pure. Metrics as
    GT-MOAC's (``J_sample``, ``ps_sample``, ``lambda``, ``td_error``, ...); its constants are
    :func:`communication_counts`."""
    spec = env.observed_spec
    pieces = learner(spec, cfg)
    has_arrays = hasattr(env, "with_arrays")

    def apply(tables: tuple[Tables, Any], state: State, key: jax.Array
              ) -> tuple[State, Metrics]:
        tab, env_arrays = tables
        live_env = env.with_arrays(env_arrays) if has_arrays else env
        rollout_key, learn_key = jax.random.split(key)
        batch = rollout(live_env, pieces.act, state.actor, rollout_key, cfg.batch_size)
        return pieces.learn_with(tab, state, batch, learn_key)

    arrays = env.arrays() if has_arrays else {}
    return Update(apply=apply, tables=(pieces.tables, arrays),
                  constants=communication_counts(spec, cfg))


def communication_counts(spec: ObservedSpec, cfg: Config) -> dict[str, float]:
    """GT-MOAC's counts (:func:`netmorl.algos.communication.communication`) with ``d``
    numbers per neighbour observation instead of one state, and, in consensus mode, the
    ``M·P`` gradient numbers per neighbour per round of the shared parameters (N.9)."""
    counts = communication(cast(Any, _SpecView(spec)), cfg)
    steps, d, graph = cfg.batch_size * spec.horizon, spec.obs_dim, spec.graph
    extra_recv = (d - 1) * steps * (graph.neighbourhoods(cfg.kappa).sizes - 1)
    extra_sent = (d - 1) * steps * graph.relay_counts(cfg.kappa)
    counts["comm_states"] = float(counts["comm_states"] * d)
    if cfg.lambda_mode == "consensus":
        size = spec.num_objectives * parameter_count(spec, cfg)
        block = spec.num_objectives * (spec.num_objectives + 1) // 2
        lam = cfg.consensus_rounds * graph.degrees() * (size - block)
        extra_recv, extra_sent = extra_recv + lam, extra_sent + lam
        counts["comm_lambda"] = float(counts["comm_lambda"] + lam.mean())
    for kind, extra in (("received", extra_recv), ("sent", extra_sent)):
        base = counts[f"comm_{kind}_mean"] * spec.n
        counts[f"comm_{kind}_mean"] = float((base + extra.sum()) / spec.n)
        counts[f"comm_{kind}_max"] = float(counts[f"comm_{kind}_max"] + extra.max())
    counts["comm_total"] = float(counts["comm_total"] + extra_recv.sum())
    return counts


class _SpecView(NamedTuple):
    spec: ObservedSpec


def parameter_count(spec: ObservedSpec, cfg: Config) -> int:
    """Number of actor parameters (what one gradient per objective holds)."""
    shapes = jax.eval_shape(learner(spec, cfg).init, jax.random.key(0))
    return int(sum(np.prod(x.shape) for x in jax.tree_util.tree_leaves(shapes.actor)))


def tabulate(state: State, env: Any) -> jax.Array:
    """The actor as GT-MOAC's table: ``theta [n, S, A]`` logits, ``theta[i, s] =`` the logits
    of π(· | one-hot of ``env.observation(s)``, agent i), for a finite NetworkedEnv (so that
    :mod:`netmorl.exact` evaluates the neural policy exactly; :func:`~netmorl.algos.
    neural_nets.table_logits`)."""
    return nets.table_logits(state.actor, env)


def sampled_policy(state: State, env: Any, cfg: Config) -> Callable[[jax.Array, jax.Array],
                                                                    jax.Array]:
    """``policy(key, obs [B, n, d]) -> actions``: the actor of ``state`` drawing actions on an
    observed environment ``env`` (what its Monte Carlo measures run)."""
    act = learner(env.observed_spec, cfg).act

    def policy(key: jax.Array, obs: jax.Array) -> jax.Array:
        return act(state.actor, obs, key)

    return policy


# ---- the algorithm ---------------------------------------------------------------------------
#: Neural GT-MOAC as the registry and the runner see it; ``policy_table`` is :func:`tabulate`.
ALGORITHM = Algorithm(name="neural", title="neural GT-MOAC", Config=Config, PRESETS=PRESETS,
                      init=init, bind=bind, policy_table=tabulate,
                      sampled_policy=sampled_policy)
preset, make_update, train, make_train, make_train_seeds = runner.entry_points(ALGORITHM)
