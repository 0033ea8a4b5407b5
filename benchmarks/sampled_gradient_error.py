"""How many episodes the sampled GT-MOAC gradient needs: relative error against exact.

At κ = the interaction graph's diameter the time-crossed critic maps have no bias
(docs/truncation.md), so the error of ``gtmoac.estimate_gradients`` there is sampling noise
alone. This prints it for increasing episode counts, with the wall time of each
estimate (the critic fitted to its fixed point on all episodes: for these ``-t`` maps the exact
step-by-step solve of ``netmorl.algos.critic_solve``) and the process's peak memory so far::

    python -m benchmarks.sampled_gradient_error --episodes 2048,8192,32768,131072
    python -m benchmarks.sampled_gradient_error --case 5-5-5-3 --episodes 2048,8192,32768,131072
    python -m benchmarks.sampled_gradient_error --case "epidemic line n=5" --map hashed-t \
        --hash-bits 8 --episodes 2048,8192,32768,131072

Columns: instance, critic map, κ, episodes, max over objectives of
‖ĝ^m − ∇J^m‖ / ‖∇J^m‖ at θ = 0 (``netmorl.truncation.relative_error``), seconds, peak
resident memory of the process (MB, ``resource.getrusage``: a high-water mark over the run).
"""

from __future__ import annotations

import argparse
import resource
import time

import jax
import numpy as np

import netmorl
from netmorl import exact
from netmorl import truncation as tr
from netmorl.algos import gtmoac

#: (name, env id, env arguments, critic map): the -t map that is exact at the diameter.
CASES = {
    "3-3-2": ("robot-paths-v0", {"network": "3-3-2"}, "pairwise-t"),
    "4-3-1": ("robot-paths-v0", {"network": "4-3-1"}, "pairwise-t"),
    "5-5-5-3": ("robot-paths-v0", {"network": "5-5-5-3"}, "pairwise-t"),
    "epidemic line n=5": ("epidemic-v0", {"n": 5, "topology": "line"}, "joint-t"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", default="2048,8192,32768",
                        help="comma-separated episode counts")
    parser.add_argument("--case", choices=sorted(CASES), default="3-3-2")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--map", default=None, help="critic map (default: the case's -t map)")
    parser.add_argument("--hash-bits", type=int, default=12, help="b of the hashed maps")
    args = parser.parse_args()
    env_id, kwargs, fmap = CASES[args.case]
    fmap = args.map or fmap
    env = netmorl.make(env_id, **kwargs)
    spec = env.spec
    kappa = spec.graph.diameter()
    cfg = gtmoac.preset("plain", kappa=kappa, features=fmap, hash_bits=args.hash_bits)
    theta = np.zeros((spec.n, spec.num_states, spec.num_actions))
    reference = exact.gradients(env, theta)
    print("| instance | map | κ | episodes | relative error | seconds | peak MB |")
    print("|---|---|---|---|---|---|---|")
    for episodes in (int(e) for e in args.episodes.split(",")):
        start = time.perf_counter()
        est = gtmoac.estimate_gradients(jax.random.key(args.seed), env, cfg, theta, episodes)
        error = float(tr.relative_error(est, reference).max())
        seconds = time.perf_counter() - start
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
        print(f"| {args.case} | `{fmap}` | {kappa} | {episodes} | {error:.3f} | "
              f"{seconds:.1f} | {peak:.0f} |", flush=True)


if __name__ == "__main__":
    main()
