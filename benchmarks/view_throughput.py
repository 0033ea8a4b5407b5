"""Cost of a step through the views against the functional core, per agent-step.

For each environment (its defaults; robot paths on ``5-5-5-3``), a jitted ``lax.scan`` over
the horizon of ``B`` episodes with random actions, through

* ``core``: ``env.step``;
* ``vector_view``: :class:`netmorl.envs.pettingzoo.VectorView` with the time step in the
  observations (one-hot ``[B, n, D]`` observations materialised every step);

and the one-episode PettingZoo view (``env.parallel_env()``, a jitted batch-of-one call per
step) over 200 steps. The best of 5 timed calls is reported, in ns per agent-step.

    python benchmarks/view_throughput.py --batch 1024
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import jax

import netmorl
from netmorl.envs.pettingzoo import VectorView

ENVS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("robot-paths-v0", {"network": "5-5-5-3"}),
    ("wireless-access-v0", {}),
    ("epidemic-v0", {}),
    ("momaland:mobeach_v0", {}),
)


def _scan(env: Any, batch: int, through_view: bool) -> Any:
    """``key → scalar`` checksum of one batched rollout (core or vector view)."""
    view = VectorView(env, include_time=True)
    spec = env.spec

    def run(key: jax.Array) -> jax.Array:
        state = env.reset(key, batch)

        def one(carry: Any, k: jax.Array) -> tuple[Any, jax.Array]:
            actions = jax.random.randint(k, (batch, spec.n), 0, spec.num_actions)
            if through_view:
                nxt, obs, rewards, term, trunc = view.step(k, carry, actions)
                return nxt, rewards.sum() + obs.sum() + term.sum() + trunc.sum()
            nxt, rewards, done = env.step(k, carry, actions)
            return nxt, rewards.sum() + done.sum()

        return jax.lax.scan(one, state, jax.random.split(key, spec.horizon))[1].sum()

    return jax.jit(run)


def _best_ns(fn: Any, per_call: int) -> float:
    fn(jax.random.key(0)).block_until_ready()  # compile
    best = float("inf")
    for repeat in range(5):
        start = time.perf_counter()
        fn(jax.random.key(repeat + 1)).block_until_ready()
        best = min(best, time.perf_counter() - start)
    return best / per_call * 1e9


def _one_episode_ns(env: Any, steps: int = 200) -> float:
    view = env.parallel_env()
    view.reset(seed=0)
    view.step({a: 0 for a in view.agents})  # compile
    start = time.perf_counter()
    for _ in range(steps):
        if not view.agents:
            view.reset()
        view.step({a: 0 for a in view.agents})
    return (time.perf_counter() - start) / (steps * env.spec.n) * 1e9


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1024, help="episodes per call")
    args = parser.parse_args(argv)
    if args.batch < 1:
        parser.error(f"--batch must be >= 1, got {args.batch}")
    print(f"{'env':28s} {'core':>10s} {'vector':>10s} {'ratio':>6s} {'one-episode':>12s}"
          "  (ns per agent-step)")
    for env_id, kwargs in ENVS:
        env = netmorl.make(env_id, **kwargs)
        per_call = args.batch * env.spec.horizon * env.spec.n
        core = _best_ns(_scan(env, args.batch, False), per_call)
        vector = _best_ns(_scan(env, args.batch, True), per_call)
        single = _one_episode_ns(env)
        print(f"{env_id:28s} {core:10.1f} {vector:10.1f} {vector / core:6.2f} {single:12.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
