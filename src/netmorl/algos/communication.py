"""What GT-MOAC's agents send each other per iteration (docs/method.md, section 2.6)."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from netmorl.envs.base import NetworkedEnv

__all__ = ["CommunicationSettings", "communication"]


class CommunicationSettings(Protocol):
    """The settings the counts read (:class:`netmorl.algos.gtmoac.Config` has them)."""

    @property
    def batch_size(self) -> int: ...  # B
    @property
    def kappa(self) -> int: ...  # κ
    @property
    def reward_radius(self) -> int: ...  # κ_r
    @property
    def lambda_mode(self) -> str: ...
    @property
    def consensus_rounds(self) -> int: ...  # K


def communication(env: NetworkedEnv, cfg: CommunicationSettings) -> dict[str, float]:
    """Numbers each agent sends and receives per iteration (docs/method.md, section 2.6).

    Counted as sent, on every link a number crosses:

    * critic states: agent i needs ``s_j(t)`` of every ``j ∈ N_i^κ \\ {i}`` at each of the
      ``B·H`` steps. No neighbour *actions* are needed: the critic is action-averaged (G.3).
      A number travels from its source along a shortest-path tree
      (:meth:`~netmorl.graphs.InteractionGraph.relay_counts`): agent i receives
      ``|N_i^κ| − 1`` per step and sends its own and those it relays;
    * rewards: ``r_j^m(t)`` of every ``j ∈ N_i^{κ_r} \\ {i}``, ``B·H·M`` per source, routed
      the same way;
    * λ: ``consensus`` sends ``K·deg_i·M(M+1)/2`` (the distinct entries of one symmetric
      M×M block per neighbour per round, what :func:`pareto_weights` averages); ``central``
      sends its block's ``M(M+1)/2`` up to a coordinator and receives ``M`` back; ``fixed``
      nothing.

    Returns ``comm_{sent,received}_{mean,max}``, ``comm_total`` (every number on every link,
    the coordinator's included) and the per-agent means ``comm_states``, ``comm_rewards``,
    ``comm_lambda`` (received).
    """
    spec = env.spec
    m, steps = spec.num_objectives, cfg.batch_size * spec.horizon
    block = m * (m + 1) // 2  # distinct entries of a symmetric M×M Gram block
    graph = spec.graph
    others_k = graph.neighbourhoods(cfg.kappa).sizes - 1
    others_r = graph.neighbourhoods(cfg.reward_radius).sizes - 1
    states, states_sent = steps * others_k, steps * graph.relay_counts(cfg.kappa)
    rewards, rewards_sent = steps * m * others_r, steps * m * graph.relay_counts(cfg.reward_radius)
    if cfg.lambda_mode == "consensus":
        lam_sent = lam_recv = cfg.consensus_rounds * graph.degrees() * block
        coordinator = 0
    elif cfg.lambda_mode == "central":
        lam_sent, lam_recv = np.full(spec.n, block), np.full(spec.n, m)
        coordinator = spec.n * block  # what the coordinator receives
    else:
        lam_sent = lam_recv = np.zeros(spec.n, np.int64)
        coordinator = 0
    sent = states_sent + rewards_sent + lam_sent
    received = states + rewards + lam_recv
    return {
        "comm_sent_mean": float(sent.mean()),
        "comm_sent_max": float(sent.max()),
        "comm_received_mean": float(received.mean()),
        "comm_received_max": float(received.max()),
        "comm_total": float(received.sum() + coordinator),
        "comm_states": float(states.mean()),
        "comm_rewards": float(rewards.mean()),
        "comm_lambda": float(lam_recv.mean()),
    }
