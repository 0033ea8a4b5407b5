"""GT-MOAC: the graph-truncated multi-objective actor-critic (docs/method.md, section 2).

Every agent ``i`` learns from its κ-hop neighbourhood only. One iteration:

1. **Sample** ``B`` episodes of ``H`` steps under the product policy π_θ (the key drives the
   rollout and nothing else).
2. **Truncated reward** (G.1): ``r̄_i^m(t) = (1/n) Σ_{j ∈ N_i^{κ_r}} r_j^m(t)``.
3. **Critic** (G.3), (G.6)–(G.8): a linear, action-averaged critic per agent and objective,
   ``Q̂_i^m(s_{N_i^κ}, a_i[, t]) = φ_iᵀ w_i^m``, fitted by ``critic_passes`` normalised batch
   TD(0) steps on the episodes (:mod:`netmorl.algos.features`). Action averaging is what lets
   the critic ignore the neighbours' actions: it needs their *states* only.
4. **Actor gradient** (G.9): ``g_i^m = (1/B) Σ_b Σ_t γ_m^t (Q̂_i^m − b_i^m) ∇_{θ_i} log π_i``
   with the optional state baseline ``b_i^m = Σ_a π_i(a|s_i) Q̂_i^m(s_{N_i^κ}, a)``.
5. **Pareto weights** (G.12)–(G.14): min-norm weights of the Gram matrix, with momentum
   ``λ ← (1 − η_λ) λ + η_λ λ̂``; ``central`` (one exact ``G = Σ_i ⟨g_i^m, g_i^{m'}⟩``),
   ``consensus`` (K rounds of Metropolis averaging of ``n ⟨g_i^m, g_i^{m'}⟩`` over the
   interaction graph, then each agent solves its own M×M problem) or ``fixed`` (λ = a
   preference: linear scalarization).
6. **Actor update** (G.15): ``θ_i ← θ_i + η_θ Σ_m λ_{i,m} g_i^m`` with ``η_θ = actor_lr · n``.

The module reads in that order: config → state → critic maths → actor maths → Pareto
weights → communication → update → the algorithm. Per iteration the cost is linear in n
(every array is ``[B, n, ·]`` per step, scans over t keep one step in memory, gradients are
scatter-adds) and nothing leaves the device inside ``update``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.algos import critic_shrink, critic_solve, features, runner, td
from netmorl.algos.actor import OWN_ACTION_MAPS, actor_coefficients, actor_gradients
from netmorl.algos.communication import communication
from netmorl.algos.registry import Algorithm, Update, check_preference
from netmorl.algos.registry import check_int as _check_int
from netmorl.algos.registry import is_real as _is_real
from netmorl.algos.split_gram import split_gram_weights
from netmorl.algos.td import fit_critic
from netmorl.algos.truncated_reward import truncated_rewards
from netmorl.algos.weighting import (
    consensus_average,
    consensus_error,
    local_grams,
    metropolis_weights,
    pareto_weights,
)
from netmorl.config import check_choices, documented
from netmorl.envs.base import NetworkedEnv
from netmorl.rollout import discounted_returns, rollout

__all__ = [
    "ALGORITHM", "LAMBDA_MODES", "OWN_ACTION_MAPS", "PRESETS", "Config", "State", "Tables",
    "actor_coefficients", "actor_gradients", "bind", "communication", "consensus_average",
    "consensus_error", "estimate_gradients", "fit_critic", "init", "learn_step", "local_grams",
    "make_gradient_estimator", "make_tables", "make_train", "make_train_seeds", "make_update",
    "metropolis_weights", "pareto_weights", "preset", "train", "truncated_rewards",
]

LAMBDA_MODES: tuple[str, ...] = ("central", "consensus", "fixed")

Metrics = dict[str, Any]


# ---- config ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Config:
    """GT-MOAC hyper-parameters (docs/method.md, section 2; the module docstring has the steps).

    The defaults are the ``default`` preset; docs/gtmoac.md ("How the defaults were chosen")
    gives the measurements behind each one (objectives, gap, margin, hypervolume; PS last).
    """

    kappa: int = documented(
        1, "κ, critic neighbourhood radius: agent i's critic sees ``s_{N_i^κ}`` (G.3)."
    )
    reward_hop: int | None = documented(
        None, "κ_r, reward neighbourhood radius of ``r̄_i`` (G.1); None means κ_r = κ."
    )
    batch_size: int = documented(16, "B, episodes sampled per iteration.")
    critic_lr: float = documented(
        1.0, "α_w ∈ (0, 1], critic step, normalised per weight by visits and active features "
        "(G.8).",
    )
    actor_lr: float = documented(
        2.0, "Actor step; the applied step is η_θ = actor_lr · n, because ∇_{θ_i} J^m shrinks "
        "like 1/n (J averages over agents) and the same actor_lr then moves logits alike at "
        "any n.",
    )
    lambda_momentum: float = documented(
        0.1, "η_λ ∈ (0, 1], momentum of the min-norm weights (1 is plain MGDA)."
    )
    critic_passes: int = documented(4, "TD(0) passes over each iteration's batch (≥ 1).")
    features: Literal[
        "additive", "local", "pairwise", "joint", "hashed", "additive-t", "local-t",
        "pairwise-t", "joint-t", "hashed-t",
    ] = documented(
        "local", "Critic feature map (G.6); in a ``-t`` map every block is one-hot in the step t "
        "too; ``hashed`` is the joint table in 2^hash_bits buckets per agent.",
    )
    hash_bits: int = documented(
        12, "b of the ``hashed`` maps: their joint states are hashed into 2^b buckets per agent "
        "(1 … 24; the other maps ignore it).",
    )
    step_features: bool = documented(
        True, "Append a one-hot of the step t to the features (finite horizon: Q depends on t)."
    )
    baseline: bool = documented(
        True, "Subtract the state baseline ``Σ_a π_i(a|s_i) Q̂_i(s_N, a)`` in the actor (G.10)."
    )
    lambda_mode: Literal["central", "consensus", "fixed"] = documented(
        "central", "How λ is found (G.12)–(G.14)."
    )
    consensus_rounds: int = documented(
        10, "K, rounds of Metropolis average consensus per iteration (``consensus`` mode)."
    )
    preference: tuple[float, ...] | None = documented(
        None, "Preference for ``fixed`` mode, one non-negative weight per objective "
        "(normalised to the simplex); None is uniform. Its length is checked against the env "
        "at init.",
        implies={"lambda_mode": "fixed"},
    )
    critic_init_scale: float = documented(0.0, "Standard deviation of the initial critic "
                                                "weights (0: start from zero).")
    gram: Literal["batch", "split"] = documented(
        "batch", "The Gram matrix of the min-norm weights (G.12): ``batch`` from the batch's "
        "gradients (noise inflates each ⟨g^m, g^m⟩); ``split`` ⟨g_A^m, g_B^m'⟩ of the two "
        "halves of the batch (G.12s, docs/gtmoac.md). ``split`` applies to ``central`` λ; "
        "``fixed`` λ has no Gram and ``consensus`` averages the batch one, so both ignore it.")
    shrink: Literal["off", "ridge", "blend", "contrast"] = documented(
        "off", "Shrink the κ-ball critic towards the κ = 0 one (docs/gtmoac.md (C.1)–(C.3)): "
        "``ridge`` pulls its weights that read a_i towards the κ = 0 critic's by a prior of "
        "``shrink_prior`` visits; ``blend`` also scales, per objective, the gradient's "
        "difference from the κ = 0 one by the part of its norm the two halves of the batch "
        "agree on; ``contrast`` puts the prior on the action contrasts only (C.2c), leaving "
        "each state context's mean free.")
    shrink_prior: float = documented(
        0.0, "ρ ≥ 0, the ridge prior of ``shrink`` in visits (C.2): a weight seen N times keeps "
        "about N / (N + ρ) of its own fit; 0 is the plain κ-ball critic.")

    def __post_init__(self) -> None:
        for name in ("kappa", "consensus_rounds"):
            _check_int(name, getattr(self, name), minimum=0)
        _check_int("hash_bits", self.hash_bits, minimum=1)
        if self.hash_bits > 24:
            raise ValueError(f"hash_bits must be at most 24, got {self.hash_bits}")
        if self.reward_hop is not None:
            _check_int("reward_hop", self.reward_hop, minimum=0)
        for name in ("batch_size", "critic_passes"):
            _check_int(name, getattr(self, name), minimum=1)
        for name in ("critic_lr", "lambda_momentum"):
            value = getattr(self, name)
            if not _is_real(value) or not 0.0 < value <= 1.0:
                raise ValueError(f"{name} must lie in (0, 1], got {value!r}")
        if not _is_real(self.actor_lr) or not (np.isfinite(self.actor_lr) and self.actor_lr > 0):
            raise ValueError(f"actor_lr must be a finite number > 0, got {self.actor_lr!r}")
        if not _is_real(self.critic_init_scale) or not (
            np.isfinite(self.critic_init_scale) and self.critic_init_scale >= 0
        ):
            raise ValueError(
                f"critic_init_scale must be a finite number >= 0, got {self.critic_init_scale!r}"
            )
        check_choices(self)  # features, lambda_mode
        for name in ("step_features", "baseline"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        check_preference(self.preference)
        critic_shrink.check_config(self)
        if self.split_gram and self.batch_size < 2:
            raise ValueError(f"gram 'split' needs batch_size >= 2 (two halves), got "
                             f"{self.batch_size}")

    @property
    def split_gram(self) -> bool:
        """Whether λ comes from the split Gram (G.12s): ``gram="split"`` with central λ."""
        return self.gram == "split" and self.lambda_mode == "central"

    @property
    def reward_radius(self) -> int:
        """κ_r, with None resolved to κ."""
        return self.kappa if self.reward_hop is None else self.reward_hop


#: Named configurations. ``default``: κ = 1 with the step-crossed ``pairwise-t`` critic, the
#: contrast prior (C.2c) of ρ = 64 visits towards the κ = 0 critic, the split Gram (G.12s),
#: the state baseline and central λ with momentum: of the settings measured at 16 episodes per
#: iteration on robot paths it is the one the gap, margin and hypervolume support
#: (docs/gtmoac.md, "How the defaults were chosen"); with ``--devices`` its whole iteration is
#: partitioned by GSPMD. ``plain``: the :class:`Config` fields as they stand, the κ-ball
#: critic of (G.6) with ``local`` features, the batch Gram and no prior; with ``--devices``
#: its critic is fitted per shard, and the speed and memory benchmarks measure it.
#: ``paper``: the study's setting, ``plain`` without the baseline; on robot paths its noisier
#: gradient estimates drive λ to congestion alone (eq. (G.10)), so PS falls but time and
#: energy end worse than at θ = 0. ``independent``: ``plain`` at
#: κ = κ_r = 0, independent learners. ``scalarized``: ``plain`` with λ fixed to a preference
#: (uniform unless given), linear scalarization. ``contrast``: ``default`` at 64 episodes per
#: iteration, the κ-curve rows of docs/truncation.md.
PRESETS: dict[str, Config] = {
    "default": Config(features="pairwise-t", shrink="contrast", shrink_prior=64.0,
                      gram="split"),
    "plain": Config(),
    "paper": Config(baseline=False),
    "independent": Config(kappa=0, reward_hop=0),
    "scalarized": Config(lambda_mode="fixed"),
    "contrast": Config(batch_size=64, features="pairwise-t", shrink="contrast",
                       shrink_prior=64.0, gram="split"),
}


# ---- state -----------------------------------------------------------------------------------
class State(NamedTuple):
    """GT-MOAC learner state.

    Attributes:
        theta: ``[n, S, A]`` policy logits.
        critic: ``[D, n, M]`` critic weights, ``critic[d, i, m] = w_i^m[d]`` over the ``D``
            features (feature-major: the layout of :mod:`netmorl.algos.features`).
        lam: ``[n, M]`` each agent's Pareto weights λ_i. All rows are equal in ``central`` and
            ``fixed`` modes; they differ in ``consensus`` mode. Starts uniform.
        step: int32 iterations done.
    """

    theta: jax.Array
    critic: jax.Array
    lam: jax.Array
    step: jax.Array


def _feature_map(env: NetworkedEnv, cfg: Config) -> features.FeatureMap:
    return features.make_feature_map(env.spec, cfg.kappa, cfg.features, cfg.step_features,
                                     hash_bits=cfg.hash_bits)


def _preference(env: NetworkedEnv, cfg: Config) -> np.ndarray:
    """The fixed-mode λ on the simplex, ``[M]``; checks the preference's length."""
    m = env.spec.num_objectives
    if cfg.preference is None:
        return np.full(m, 1.0 / m)
    if len(cfg.preference) != m:
        raise ValueError(
            f"preference {list(cfg.preference)} has {len(cfg.preference)} entries but "
            f"{env.env_id or type(env).__name__} has M={m} objectives {list(env.spec.objectives)}"
        )
    pref = np.asarray(cfg.preference, dtype=np.float64)
    return pref / pref.sum()


def _check(env: NetworkedEnv, cfg: Config) -> None:
    if not isinstance(cfg, Config):
        raise ValueError(f"cfg must be a gtmoac.Config, got {type(cfg).__name__}")
    if not isinstance(env, NetworkedEnv):
        raise ValueError(f"env must be a NetworkedEnv, got {type(env).__name__}")
    _preference(env, cfg)
    env.spec.graph.check_radius(env.env_id or type(env).__name__, kappa=cfg.kappa,
                                reward_hop=cfg.reward_hop)


def init(key: jax.Array, env: NetworkedEnv, cfg: Config) -> State:
    """θ = 0 (uniform policy), the critic at ``critic_init_scale · N(0, 1)`` (zero by
    default), λ uniform (or the preference in ``fixed`` mode). Traceable in ``key``."""
    _check(env, cfg)
    spec = env.spec
    fmap = _feature_map(env, cfg)
    # With ``shrink`` the own and the neighbour critic side by side (critic_shrink).
    shape = (fmap.num_features, spec.n, spec.num_objectives * (1 + (cfg.shrink != "off")))
    if cfg.critic_init_scale > 0:
        critic = cfg.critic_init_scale * jax.random.normal(key, shape, jnp.float32)
    else:  # no random draw: at large n it would cost several tables' worth of memory
        critic = jnp.zeros(shape, jnp.float32)
    if cfg.lambda_mode == "fixed":
        lam0 = _preference(env, cfg)
    else:
        lam0 = np.full(spec.num_objectives, 1.0 / spec.num_objectives)
    return State(
        theta=jnp.zeros((spec.n, spec.num_states, spec.num_actions), jnp.float32),
        critic=critic,
        lam=jnp.broadcast_to(jnp.asarray(lam0, jnp.float32), (spec.n, spec.num_objectives)),
        step=jnp.zeros((), jnp.int32),
    )


# ---- update ----------------------------------------------------------------------------------
class Tables(NamedTuple):
    """The static arrays an update reads, on the device.

    They are passed to the compiled update as an argument, not embedded in it: at large n an
    embedded ``[n, ·]`` constant costs compile memory several times its size.

    Attributes:
        fmap: the critic's :class:`~netmorl.algos.features.FeatureMap` (device arrays).
        reward_index, reward_mask: ``[n, K_r]`` padded ``N_i^{κ_r}`` (G.1).
        neighbours, weights: ``[n, K_1]`` Metropolis consensus weights (G.14).
        preference: ``[M]`` the fixed-mode λ.
        env_arrays: the environment's own tables (:meth:`NetworkedEnv.arrays`), which the
            rollout steps through ``env.with_arrays``.
    """

    fmap: features.FeatureMap
    reward_index: jax.Array
    reward_mask: jax.Array
    neighbours: jax.Array
    weights: jax.Array
    preference: jax.Array
    env_arrays: dict[str, jax.Array]


def make_tables(env: NetworkedEnv, cfg: Config) -> Tables:
    """The :class:`Tables` of ``env`` under ``cfg``."""
    spec = env.spec
    reward_nbh = spec.graph.neighbourhoods(cfg.reward_radius)
    neighbours, weights = metropolis_weights(spec.graph)
    return Tables(
        fmap=_feature_map(env, cfg).on_device(),
        reward_index=jnp.asarray(reward_nbh.index),
        reward_mask=jnp.asarray(reward_nbh.mask),
        neighbours=jnp.asarray(neighbours),
        weights=jnp.asarray(weights, jnp.float32),
        preference=jnp.asarray(_preference(env, cfg), jnp.float32),
        env_arrays=env.arrays(),
    )


#: Steps 3 and 4 of an iteration: ``learn(fmap, critic, theta, states, actions, rewards_bar)
#: -> (critic, td_rms, grads)`` with the shapes of :func:`fit_critic` and
#: :func:`actor_gradients` (:func:`learn_step` on one device; per device in
#: :mod:`netmorl.algos.sharding`).
Learn = Callable[..., tuple[jax.Array, jax.Array, jax.Array]]


def learn_step(
    fmap: features.FeatureMap,
    critic: jax.Array,
    theta: jax.Array,
    states: jax.Array,
    actions: jax.Array,
    rewards_bar: jax.Array,
    gamma: jax.Array,
    cfg: Config,
    own_states: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The critic fit (G.8) then the actor gradients (G.9) of one batch.

    Args:
        fmap, critic, theta, actions, rewards_bar, gamma: as in :func:`fit_critic` and
            :func:`actor_gradients`; states: ``[H, B, n]`` every agent's states (the
            features read the neighbours'); own_states: the same states of the agents whose
            gradients are computed (default: ``states``; a device's own agents when split).

    Returns:
        ``(critic [D, n, M], td_rms [M], grads [M, n, S, A])``.
    """
    own_states = states if own_states is None else own_states
    # The general actor reads the batch's feature indices too: computed once for both.
    # The closed-form actor does not, and the critic then computes them block by block.
    idx = None
    if not (cfg.baseline and fmap.name in OWN_ACTION_MAPS):
        idx = features.batch_indices(fmap, states, actions)
    critic, td_rms = fit_critic(critic, fmap, states, actions, rewards_bar, gamma, cfg, idx)
    # The actor's buffers need not coexist with the critic's: the barrier keeps XLA from
    # scheduling the actor's batch work before the fit ends.
    critic, own_states, actions, idx = jax.lax.optimization_barrier(
        (critic, own_states, actions, idx))
    grads = actor_gradients(theta, critic, fmap, own_states, actions, gamma, cfg.baseline, idx)
    return critic, td_rms, grads


def _update_fn(
    env: NetworkedEnv, cfg: Config, learn: Learn | None = None
) -> Callable[[Tables, State, jax.Array], tuple[State, Metrics]]:
    """The pure (un-jitted) GT-MOAC iteration ``(tables, state, key) -> (state, metrics)``;
    see :func:`bind`. ``learn`` replaces :func:`learn_step` (steps 3 and 4)."""
    _check(env, cfg)
    # The per-shard fit (sharding.split_update) computes neither the halves' gradients nor
    # the κ = 0 critic; sharding.compile_sharded partitions the whole iteration instead.
    if learn is not None and cfg.split_gram:
        raise ValueError("gram 'split' needs the whole iteration, not the critic fitted per "
                         "shard; use gram 'batch' (the 'plain' preset) there")
    if learn is not None and cfg.shrink != "off":
        raise ValueError(f"shrink {cfg.shrink!r} needs the whole iteration, not the critic "
                         "fitted per shard; use shrink 'off' (the 'plain' preset) there")
    spec = env.spec
    gamma = jnp.asarray(spec.gamma, jnp.float32)
    actor_step = cfg.actor_lr * spec.n
    agent_steps = cfg.batch_size * spec.horizon * spec.n

    def one_device(fmap: Any, critic: jax.Array, theta: jax.Array, states: jax.Array,
                   actions: jax.Array, rewards_bar: jax.Array
                   ) -> tuple[jax.Array, jax.Array, jax.Array]:
        return learn_step(fmap, critic, theta, states, actions, rewards_bar, gamma, cfg)

    steps_3_4: Learn = one_device if learn is None else learn

    def update(tables: Tables, state: State, key: jax.Array) -> tuple[State, Metrics]:
        live_env = env.with_arrays(tables.env_arrays)

        def reward_map(rewards: jax.Array) -> tuple[jax.Array, jax.Array]:
            """Per step: r̄ (G.1) and the team reward (1/n) Σ_i r_i (for J_sample)."""
            bar = truncated_rewards(rewards, tables.reward_index, tables.reward_mask)
            if cfg.shrink != "off":  # the own share r_i / n beside r̄ (C.1)
                bar = jnp.concatenate([rewards / rewards.shape[-2], bar], axis=-1)
            return bar, rewards.mean(axis=-2)

        # The raw [H, B, n, M] rewards are never stored: each step keeps r̄ and the mean.
        # States and actions stored as uint8 (S, A ≤ 256): a quarter of int32 at large n.
        traj = rollout(live_env, state.theta, key, cfg.batch_size, reward_map, compact=True)
        rewards_bar, team_rewards = traj.rewards
        # s_H is never needed (φ(H) = 0); slicing it off lets XLA drop rollout's concatenation.
        states, actions = traj.states[:-1], traj.actions
        if cfg.shrink == "off":
            critic, td_rms, grads = steps_3_4(tables.fmap, state.critic, state.theta, states,
                                              actions, rewards_bar)
            actor_critic = critic
        else:
            critic, td_rms, grads, actor_critic = critic_shrink.learn_step(
                tables.fmap, state.critic, state.theta, states, actions, rewards_bar, gamma, cfg,
                steps_3_4)
        consensus = (tables.neighbours, tables.weights)
        if cfg.split_gram:  # the halves' gradients under the critic of the whole batch
            half = cfg.batch_size // 2
            half_a, half_b = (actor_gradients(state.theta, actor_critic, tables.fmap,
                                              states[:, part], actions[:, part], gamma,
                                              cfg.baseline)
                              for part in (slice(0, half), slice(half, 2 * half)))
            lam, ps, lam_central = split_gram_weights(half_a, half_b, state.lam,
                                                      cfg.lambda_momentum)
        else:
            lam, ps, lam_central = pareto_weights(grads, state.lam, cfg, consensus,
                                                  tables.preference)
        theta = state.theta + actor_step * jnp.einsum("nm,mnsa->nsa", lam, grads)
        lam_mean = lam.mean(axis=0)
        metrics = {
            "J_sample": discounted_returns(team_rewards, gamma).mean(axis=0),
            "ps_sample": ps,
            "lambda": lam_mean,
            "lambda_disagreement": jnp.max(jnp.abs(lam - lam_mean)),
            "lambda_consensus_error": consensus_error(lam, state.lam, lam_central, cfg),
            "td_error": td_rms,
            "agent_steps": jnp.asarray(agent_steps, jnp.int32),
        }
        return State(theta, critic, lam, state.step + 1), metrics

    return update


def bind(env: NetworkedEnv, cfg: Config) -> Update:
    """The GT-MOAC iteration on ``env`` under ``cfg``: ``update(state, key) -> (state,
    metrics)``, pure (:class:`~netmorl.algos.registry.Update`; the runner compiles it).

    ``key`` drives the rollout. Metrics: ``J_sample [M]`` (batch mean of
    ``Σ_t γ_m^t (1/n) Σ_i r_i^m``), ``ps_sample`` (Pareto-stationarity of the *sampled*
    gradients, an estimate biased upwards by their noise), ``lambda [M]`` (mean over agents),
    ``lambda_disagreement`` (``max_i ‖λ_i − mean λ‖_∞``, 0 unless consensus),
    ``lambda_consensus_error`` (:func:`consensus_error`), ``td_error [M]``
    (RMS TD error of the last critic pass; r̄ carries the 1/n of (G.1)), ``agent_steps``
    (B·H·n); its constants are the ``comm_*`` counts of :func:`communication`.
    """
    return Update(apply=_update_fn(env, cfg), tables=make_tables(env, cfg),
                  constants=communication(env, cfg))


# ---- gradient estimate at a fixed policy ------------------------------------------------------
def estimate_gradients(
    key: jax.Array,
    env: NetworkedEnv,
    cfg: Config,
    theta: Any,
    episodes: int,
    *,
    max_passes: int = 2000,
    tol: float = 1e-5,
    solve: Literal["auto", "td"] = "auto",
) -> np.ndarray:
    """GT-MOAC's per-objective gradient estimate at a frozen policy θ, critic at its fixed point.

    Samples ``episodes`` episodes under π_θ (``key`` drives them), forms the truncated rewards
    (docs/method.md eq. (G.1)), fits the critic to the fixed point of its batch TD(0) steps
    (G.8) from zero weights on all episodes, and returns the actor gradient (G.9) under that
    critic: the number to compare with :func:`netmorl.exact.gradients`. Its error mixes
    sampling noise, which falls with ``episodes``, and the bias of the critic's feature class,
    which does not (:mod:`netmorl.truncation` computes the bias exactly).

    The fixed point: for a time-crossed map (``-t``) whose cells fit
    (:func:`~netmorl.algos.critic_solve.solvable`) it is solved step by step
    (:func:`netmorl.algos.critic_solve.fixed_point`, docs/truncation.md eq. (T.1)), on
    episodes sampled :data:`~netmorl.algos.critic_solve.CHUNK_EPISODES` at a time (chunk
    ``c > 0`` driven by ``fold_in(key, c)``), so memory grows with the stored episodes only;
    otherwise (or with ``solve="td"``) the TD passes run until ten passes change no weight by
    more than ``tol`` times the largest weight (at most ``max_passes`` passes) on one batch.

    Args:
        key: PRNG key; env: the environment; cfg: the GT-MOAC config (``kappa``,
            ``reward_hop``, ``features``, ``step_features``, ``baseline``, ``critic_lr`` are
            read; the λ and actor fields are not).
        theta: ``[n, S, A]`` policy logits.
        episodes: number of sampled episodes (≥ 1).
        max_passes, tol: the TD iteration's limit and tolerance.
        solve: ``"auto"`` (the step-by-step solve where the map allows) or ``"td"`` (the TD
            passes for every map).

    Returns:
        ``[M, n, S, A]`` float64 gradient estimates.
    """
    return make_gradient_estimator(env, cfg, episodes, max_passes=max_passes, tol=tol,
                                   solve=solve)(key, theta)


def make_gradient_estimator(
    env: NetworkedEnv, cfg: Config, episodes: int, *, max_passes: int = 2000,
    tol: float = 1e-5, solve: Literal["auto", "td"] = "auto",
) -> Callable[[jax.Array, Any], np.ndarray]:
    """:func:`estimate_gradients` compiled once for ``(env, cfg, episodes)``: a function
    ``(key, theta) -> [M, n, S, A]`` to call at many θ."""
    _check(env, cfg)
    _check_int("episodes", episodes, minimum=1)
    _check_int("max_passes", max_passes, minimum=1)
    if solve not in ("auto", "td"):
        raise ValueError(f"solve must be 'auto' or 'td', got {solve!r}")
    spec = env.spec
    shape = (spec.n, spec.num_states, spec.num_actions)
    tables = make_tables(env, cfg)
    gamma = jnp.asarray(spec.gamma, jnp.float32)
    passes = 10

    def estimate(tab: Tables, key: jax.Array, theta: jax.Array) -> jax.Array:
        fmap = tab.fmap
        live_env = env.with_arrays(tab.env_arrays)
        traj = rollout(live_env, theta, key, episodes,
                       lambda r: truncated_rewards(r, tab.reward_index, tab.reward_mask))
        states, actions, rewards_bar = traj.states[:-1], traj.actions, traj.rewards
        idx = features.batch_indices(fmap, states, actions)

        def fit(carry: tuple[jax.Array, jax.Array, jax.Array]) -> tuple[Any, ...]:
            critic, _, done = carry
            new, _ = td.td_update(critic, fmap, states, actions, rewards_bar, gamma,
                                        cfg.critic_lr, passes, idx=idx)
            scale = jnp.maximum(jnp.max(jnp.abs(new)), 1e-30)
            return new, jnp.max(jnp.abs(new - critic)) / scale, done + passes

        def unfinished(carry: tuple[jax.Array, jax.Array, jax.Array]) -> jax.Array:
            _, change, done = carry
            return (change > tol) & (done < max_passes)

        zero = jnp.zeros((fmap.num_features, spec.n, spec.num_objectives), jnp.float32)
        critic, _, _ = jax.lax.while_loop(
            unfinished, fit, (zero, jnp.asarray(jnp.inf, jnp.float32), jnp.asarray(0)))
        return actor_gradients(theta, critic, fmap, states, actions, gamma, cfg.baseline, idx)

    def sample(tab: Tables, key: jax.Array, theta: jax.Array, count: int) -> tuple[Any, ...]:
        traj = rollout(env.with_arrays(tab.env_arrays), theta, key, count,
                       lambda r: truncated_rewards(r, tab.reward_index, tab.reward_mask),
                       compact=True)
        return traj.states[:-1], traj.actions, traj.rewards

    def chunk_gradients(tab: Tables, theta: jax.Array, critic: jax.Array, states: jax.Array,
                        actions: jax.Array) -> jax.Array:
        return actor_gradients(theta, critic, tab.fmap, states, actions, gamma, cfg.baseline)

    chunk = critic_solve.CHUNK_EPISODES
    sizes = [min(chunk, episodes - start) for start in range(0, episodes, chunk)]
    sample_jit = jax.jit(sample, static_argnums=3)
    gradients_jit = jax.jit(chunk_gradients)

    def solved(tab: Tables, key: jax.Array, theta: jax.Array) -> np.ndarray:
        parts = [sample_jit(tab, key if c == 0 else jax.random.fold_in(key, c), theta, size)
                 for c, size in enumerate(sizes)]
        states, actions, rewards_bar = (jnp.concatenate(x, axis=1) for x in zip(*parts,
                                                                                strict=True))
        critic = critic_solve.fixed_point(tab.fmap, spec.num_states, states, actions,
                                          rewards_bar, gamma)
        total = np.zeros((spec.num_objectives,) + shape)
        for (s, a, _), size in zip(parts, sizes, strict=True):
            total += np.asarray(gradients_jit(tab, theta, critic, s, a), np.float64) * size
        return total / episodes

    exact_solve = solve == "auto" and critic_solve.solvable(tables.fmap, spec.num_states,
                                                            spec.horizon)
    compiled = solved if exact_solve else jax.jit(estimate)

    def call(key: jax.Array, theta: Any) -> np.ndarray:
        theta = jnp.asarray(theta, jnp.float32)
        if theta.shape != shape:
            raise ValueError(
                f"theta must have shape [n, S, A] = {list(shape)}, got {list(theta.shape)}")
        return np.asarray(compiled(tables, key, theta), np.float64)

    return call


# ---- the algorithm ---------------------------------------------------------------------------
#: GT-MOAC as the registry and the runner see it.
ALGORITHM = Algorithm(name="gtmoac", title="GT-MOAC", Config=Config, PRESETS=PRESETS, init=init,
                      bind=bind)
#: ``preset(name, **overrides)`` and the runner's entry points, bound to this algorithm.
preset, make_update, train, make_train, make_train_seeds = runner.entry_points(ALGORITHM)
