"""momaland:mobeach_v0 and momaland:mogem_mining_v0 against MOMAland's own implementations,
hand-computed cases, the exact evaluator, argument errors and the views."""

from __future__ import annotations

import contextlib
import io
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import netmorl
from netmorl import exact
from netmorl.envs.momaland import MOBeach, MOGemMining
from netmorl.testing import check_env

pytest.importorskip("momaland")


def _momaland_beach(**kwargs):
    from momaland.envs.beach import mobeach_v0

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return mobeach_v0.parallel_env(**kwargs)


# ---- the beach ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs",
    [dict(num_agents=12, sections=4, capacity=3),
     dict(num_agents=9, sections=5, capacity=2, reward_mode="team", num_timesteps=3,
          type_distribution=(0.2, 0.3, 0.5))],
)
def test_beach_matches_momaland_step_by_step(kwargs):
    ours = netmorl.make("momaland:mobeach_v0", **kwargs)
    theirs = _momaland_beach(**kwargs)
    rng = np.random.default_rng(0)
    for episode in range(4):
        obs, _ = theirs.reset(seed=episode)
        types, sections = np.array(theirs._types), np.array(theirs._state)
        states = jnp.asarray(ours.encode(types, sections, 0), jnp.int32)
        for t in range(ours.spec.horizon):
            kind, where, clock = ours.decode(states)
            np.testing.assert_array_equal(kind, [obs[a][0] for a in theirs.possible_agents])
            np.testing.assert_array_equal(where, [obs[a][1] for a in theirs.possible_agents])
            assert np.all(np.asarray(clock) == t)
            actions = rng.integers(0, 3, ours.spec.n)
            obs, rewards, *_ = theirs.step(dict(zip(theirs.possible_agents, actions.tolist(),
                                                    strict=True)))
            nxt = ours.next_states(states, jnp.asarray(actions))
            got = np.asarray(ours.reward(states, jnp.asarray(actions), nxt))
            want = np.stack([rewards[a] for a in theirs.possible_agents])
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
            np.testing.assert_array_equal(ours.decode(nxt)[1], theirs._state)
            states = nxt


def test_beach_start_is_momalands_distribution():
    env = netmorl.make("momaland:mobeach_v0", num_agents=3, sections=2,
                       type_distribution=(1, 3), position_distribution=(0.25, 0.75))
    rho = env.initial_distribution()[0]
    for kind, pk in enumerate((0.25, 0.75)):
        for section, ps in enumerate((0.25, 0.75)):
            assert rho[env.encode(kind, section, 0)] == pytest.approx(pk * ps)
    assert rho.sum() == pytest.approx(1.0)


def test_beach_user_graph_counts_neighbours_only():
    # a line 0-1-2, everyone in section 0 at the last step, one type each of (0, 1, 0)
    env = MOBeach(num_agents=3, sections=2, capacity=2, graph=[[0, 1], [1, 2]])
    states = jnp.asarray([env.encode(0, 0, 0), env.encode(1, 0, 0), env.encode(0, 0, 0)])
    stay = jnp.ones(3, jnp.int32)
    r = np.asarray(env.reward(states, stay, env.next_states(states, stay)))
    cap = lambda c: c * np.exp(-c / 2)  # noqa: E731
    np.testing.assert_allclose(r[:, 0], [cap(2), cap(3), cap(2)], rtol=1e-6)
    np.testing.assert_allclose(r[:, 1], [0.5, 1 / 3, 0.5], rtol=1e-6)


def test_beach_out_of_range_actions_stay():
    env = netmorl.make("momaland:mobeach_v0", num_agents=2, sections=3)
    states = jnp.asarray([env.encode(0, 1, 0), env.encode(1, 0, 0)])
    np.testing.assert_array_equal(env.next_states(states, jnp.array([7, -1])),
                                  env.next_states(states, jnp.array([1, 1])))
    np.testing.assert_array_equal(env.decode(env.next_states(states, jnp.array([2, 0])))[1],
                                  [2, 0])  # right from 1, left clipped at 0


def test_beach_exact_objectives_by_hand():
    # two agents of type 0 and 1 (certain), both start in section 0 of 2, one step
    env = netmorl.make("momaland:mobeach_v0", num_agents=2, sections=2, capacity=1,
                       type_distribution=(1.0, 1.0), position_distribution=(1.0, 0.0))
    theta = np.zeros((2, env.spec.num_states, 3))
    theta[:, :, 1] = 60.0  # both stay: together in section 0
    j = exact.objectives(env, theta)
    # types are uniform: P(different types) = 1/2 gives mixture 1/2, else 0
    np.testing.assert_allclose(j, [2 * np.exp(-2.0), 0.25], rtol=1e-6)


# ---- gem mining ---------------------------------------------------------------------------
def _momaland_gems(**kwargs):
    from momaland.envs.gem_mining import mogem_mining_v0

    return mogem_mining_v0.parallel_env(**kwargs)


@pytest.mark.parametrize("kwargs", [dict(), dict(num_agents=7, num_objectives=3, seed=3,
                                                 max_connectivity=3, max_workers=9)])
def test_gem_mining_instance_is_momalands(kwargs):
    ours = MOGemMining(**kwargs)
    theirs = _momaland_gems(**{"num_agents": 5, **kwargs})
    agents = theirs.possible_agents
    assert ours.workers.tolist() == [theirs.workers[a][0] for a in agents]
    assert ours.connectivity.tolist() == [int(theirs.action_space(a).n) for a in agents]
    assert [int(theirs.action_space(a).start) for a in agents] == list(range(ours.spec.n))
    assert ours.num_mines == theirs.num_mines
    # MOMAland 0.2.0 keeps the base probabilities in an int array: all truncated to 0
    assert all(not np.any(p) for p in theirs.base_probabilities.values())
    # correlated draws: each type takes part of what the earlier ones left of max_prob
    assert np.all(ours.base_probabilities > 0) and np.all(ours.base_probabilities.sum(1) < 0.5)


def _slow_gem_probabilities(env, actions):
    """``[n, M]`` distribution rows per type by looping over mines: ``{village: [M][C+1]}``."""
    n, m = env.spec.n, env.spec.num_objectives
    workers_at = np.zeros(env.num_mines + 1)
    for j in range(n):
        mine = j + actions[j] if 0 <= actions[j] < env.connectivity[j] else env.num_mines
        workers_at[mine] += env.workers[j]
    out = np.zeros((n, m, env.max_gems + 1))
    for i in range(n):
        for k in range(m):
            dist = np.zeros(env.max_gems + 1)
            dist[0] = 1.0
            for mine in range(env.num_mines):
                if min(mine, n - 1) != i:
                    continue
                w = workers_at[mine]
                p = 0.0 if w == 0 else min(env.trunc_probability,
                                           env.w_bonus**w * env.base_probabilities[mine, k])
                dist = dist * (1 - p) + np.concatenate([[0.0], dist[:-1]]) * p
            out[i, k] = dist
    return out


def test_gem_mining_transitions_match_a_slow_loop():
    env = MOGemMining(num_agents=6, num_objectives=2, max_connectivity=3)
    rng = np.random.default_rng(1)
    count = env.max_gems + 1
    for _ in range(10):
        actions = rng.integers(-1, 5, env.spec.n)
        probs = np.asarray(env.transition_probs(jnp.zeros(env.spec.n, jnp.int32),
                                                jnp.asarray(actions)))
        per_type = _slow_gem_probabilities(env, actions)
        for i in range(env.spec.n):
            joint = np.outer(per_type[i, 1], per_type[i, 0]).reshape(-1)  # type 0 low digit
            np.testing.assert_allclose(probs[i], joint, atol=1e-6)
        assert probs.shape == (env.spec.n, count**2)


def test_gem_mining_hand_computed_and_exact():
    env = MOGemMining(num_agents=2, num_objectives=2, max_connectivity=2, w_bonus=1.5,
                      trunc_probability=0.9)
    b, w = env.base_probabilities, env.workers
    # both villages send to mine 1 (village 0's action 1, village 1's action 0)
    p = np.asarray(env.gem_probabilities(jnp.array([1, 0])))
    want_mine1 = np.minimum(0.9, 1.5 ** (w[0] + w[1]) * b[1])
    np.testing.assert_allclose(p[1, 0], want_mine1, rtol=1e-6)  # mine 1 belongs to village 1
    np.testing.assert_allclose(p[0, 0], 0.0)  # nobody at mine 0
    theta = np.zeros((2, env.spec.num_states, 2))
    theta[0, :, 1] = theta[1, :, 0] = 60.0
    np.testing.assert_allclose(exact.objectives(env, theta), want_mine1 / 2, rtol=1e-5)
    theta = np.zeros((2, env.spec.num_states, 2))
    theta[0, :, 0] = theta[1, :, 0] = 60.0  # each village at its own first mine
    want = (np.minimum(0.9, 1.5 ** w[0] * b[0]) + np.minimum(0.9, 1.5 ** w[1] * b[1])) / 2
    np.testing.assert_allclose(exact.objectives(env, theta), want, rtol=1e-5)


# ---- both ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [("momaland:mobeach_v0", dict(reward_mode="team", num_timesteps=3, graph=[[0, 1], [1, 2]],
                                  num_agents=3)),
     ("momaland:mogem_mining_v0", dict(horizon=3, num_objectives=3, num_agents=4))],
)
def test_check_env_on_parameter_combinations(env_id, kwargs):
    check_env(netmorl.make(env_id, **kwargs), parallel=False, batch_size=3)


@pytest.mark.parametrize("env_id", ["momaland:mobeach_v0", "momaland:mogem_mining_v0"])
def test_momaland_api_test_on_the_views(env_id):
    from momaland.test.api_test import api_test
    from momaland.utils.conversions import mo_parallel_to_aec

    view = netmorl.make(env_id).parallel_env(observation="one_hot")
    for i, agent in enumerate(view.possible_agents):
        view.action_space(agent).seed(i)
    with contextlib.redirect_stdout(io.StringIO()) as out, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        api_test(mo_parallel_to_aec(view), num_cycles=10)
    assert "Passed API test" in out.getvalue()


@pytest.mark.parametrize(
    ("cls", "kwargs", "message"),
    [(MOBeach, {"num_agents": 0}, "num_agents must be a positive integer, got 0"),
     (MOBeach, {"reward_mode": "solo"}, "unknown reward_mode 'solo' for momaland:mobeach_v0"),
     (MOBeach, {"position_distribution": [1, 1]}, "position_distribution needs 6 entries"),
     (MOBeach, {"type_distribution": [-1, 2]}, "type_distribution must be nonnegative"),
     (MOBeach, {"graph": [[0, 11]]}, "out of range"),
     (MOGemMining, {"min_connectivity": 1}, "2 <= min_connectivity <= max_connectivity"),
     (MOGemMining, {"min_workers": 6}, "min_workers 6 exceeds max_workers 5"),
     (MOGemMining, {"max_prob": 1.5}, r"max_prob must be a probability in \[0, 1\]"),
     (MOGemMining, {"num_objectives": 5}, "num_objectives must be at most 4"),
     (MOGemMining, {"max_prob": 0.02}, "leaves no room"),
     (MOGemMining, {"w_bonus": 0}, "w_bonus must be > 0")],
)
def test_bad_arguments_are_named(cls, kwargs, message):
    with pytest.raises(ValueError, match=message):
        cls(**kwargs)


def test_pictures():
    pytest.importorskip("matplotlib")
    for env_id in ("momaland:mobeach_v0", "momaland:mogem_mining_v0"):
        env = netmorl.make(env_id)
        image = env.render_rgb()
        assert image.dtype == np.uint8 and image.ndim == 3
