"""Grow the shipped reference fronts until no committed run and no fresh exact ascent beats them.

For each network of ``netmorl.experiments.fronts.reference.REFERENCE_NETWORKS``, the front in
``--base`` (default: the shipped one) is grown in two steps and written to ``--out``:

1. **polishing** (:func:`~netmorl.experiments.fronts.reference.extend_reference`): the end
   policies of training runs, ascended by exact MGDA; given as the ``.npz`` files of
   ``benchmarks/kappa_samples.py --thetas`` (default: every
   ``benchmarks/results/kappa-samples-thetas-*.npz``) and the training rows of a truncation
   study's ``truncation.json`` (``--retrain``), whose runs are retrained here from their seeds
   (their stored ``J`` is checked). A policy already polished into the front (its digest is
   in the front's ``extensions``) is skipped;
2. **fresh rounds** (:func:`~netmorl.experiments.fronts.fresh.grow_until_unbeaten`): batches of
   ``--starts`` random starts, each ascended by the ``--solvers`` (exact MGDA, and scalarized
   ascent on a uniformly drawn preference), and ``--continuation`` scalarized ascents
   warm-started from the best policy found so far for their preference, on seeds from
   ``--seed`` on; each batch is measured against the front before it is added, and the
   rounds stop at the first batch that does not beat the front by more than ``--tolerance``.

A rerun with nothing new to polish, on a front whose last fresh round passed, changes nothing
and writes nothing, so the command stays cheap after other studies add end points:

    python -m benchmarks.rebuild_fronts

The shipped fronts (already holding the truncation study's polished runs) were grown by
these calls, and then copied into ``src/netmorl/data/fronts``. On ``4-3-1`` the first call
stopped at its round limit and the second at a round that passed; later rounds beat the front
again, so a third call went on at a stricter ``--tolerance`` (it reached its round limit) and
a fourth at the default until a round passed:

    python -m benchmarks.rebuild_fronts --max-rounds 8 --out runs/fronts-new
    python -m benchmarks.rebuild_fronts --networks 4-3-1 --base runs/fronts-new \
        --max-rounds 20 --out runs/fronts-new
    python -m benchmarks.rebuild_fronts --networks 4-3-1 --base runs/fronts-new \
        --max-rounds 15 --tolerance 0.0025 --out runs/fronts-new
    python -m benchmarks.rebuild_fronts --networks 4-3-1 --base runs/fronts-new \
        --max-rounds 12 --out runs/fronts-new

``--check`` prints the least gaps of the held-out check of the tests
(:data:`~netmorl.experiments.fronts.fresh.HELD_OUT`) instead.

docs/measures.md (section 1) describes the construction and what was measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import time
from pathlib import Path

import jax
import numpy as np

import netmorl
from netmorl import exact
from netmorl.algos import gtmoac
from netmorl.experiments.fronts import fresh
from netmorl.experiments.fronts import reference as ref
from netmorl.experiments.fronts.measures import front_gap

RESULTS = Path(__file__).resolve().parent / "results"


def retrained_policies(path: Path, network: str) -> np.ndarray:
    """``[P, n, S, A]``: the end policies of a truncation study's training runs on
    ``network``, retrained from their seeds; their exact J must be the stored one."""
    payload = json.loads(path.read_text())
    env = netmorl.make("robot-paths-v0", network=network)
    evaluator = exact.evaluator(env)
    out = []
    for row in payload["training"]:
        if row["case"] != network:
            continue
        cfg = gtmoac.preset("plain", kappa=row["kappa"], features=row["features"],
                            batch_size=row["batch_size"])
        keys = jax.random.split(jax.random.key(0), row["seeds"])
        states, _ = gtmoac.make_train_seeds(env, cfg, row["iterations"], row["seeds"])(keys)
        thetas = np.asarray(states.theta, np.float64)
        got = np.asarray([evaluator.objectives(t) for t in thetas])
        if not np.allclose(got, np.asarray(row["J"]), atol=1e-5):
            raise ValueError(f"{path}: retraining {network} {row['features']} κ={row['kappa']} "
                             f"B={row['batch_size']} does not give its stored J")
        out.append(thetas)
    return np.concatenate(out) if out else np.zeros((0, *evaluator.shape))


def policy_digest(theta: np.ndarray) -> str:
    """A short digest of one policy's logits ``[n, S, A]`` (as float32): which policies a
    front has already polished."""
    return hashlib.sha256(np.ascontiguousarray(theta, np.float32).tobytes()).hexdigest()[:16]


def polished_digests(front: ref.ReferenceFront) -> set[str]:
    return {d for e in front.extensions for d in e.get("polished_digests", ())}


def new_policies(front: ref.ReferenceFront, network: str, npz: list[Path],
                 retrain: list[Path]) -> tuple[np.ndarray, list[str]]:
    """``([P, n, S, A], sources)``: the given run end policies not yet polished into ``front``."""
    env = netmorl.make("robot-paths-v0", network=network)
    spec = env.spec
    found = [np.zeros((0, spec.n, spec.num_states, spec.num_actions))]
    sources = []
    for path in npz:
        with np.load(path) as data:
            for key in data.files:
                if key.split("|")[0] == network:
                    found.append(data[key])
                    sources.append(f"{path.as_posix()}:{key}")
    for path in retrain:
        found.append(retrained_policies(path, network))
        sources.append(f"{path.as_posix()} (retrained)")
    thetas = np.concatenate(found)
    seen = polished_digests(front)
    fresh_mask = np.asarray([policy_digest(t) not in seen for t in thetas], bool)
    return thetas[fresh_mask] if len(thetas) else thetas, sources


def grow(front: ref.ReferenceFront, network: str, args: argparse.Namespace) -> ref.ReferenceFront:
    thetas, sources = new_policies(front, network, args.polish, args.retrain)
    if len(thetas):
        extension = ref.Extension(random_starts=0, polish_iterations=args.polish_iterations)
        ends = np.asarray([exact.evaluator(netmorl.make("robot-paths-v0", network=network))
                           .objectives(t) for t in thetas])
        grown = ref.extend_reference(front, extension, thetas,
                                     polish_source="; ".join(sources), log=print)
        *rest, last = grown.extensions
        last = {**last, "polished_digests": [policy_digest(t) for t in thetas]}
        front = dataclasses.replace(grown, extensions=(*rest, last))
        print(f"{network}: polished {len(thetas)} new run policies; their least gap "
              f"{min(front_gap(j, front.points) for j in ends):.4f} to the grown front")
    batch = fresh.FreshAscents(starts=args.starts, iterations=args.iterations,
                               record_every=args.record_every, solvers=tuple(args.solvers),
                               seed=args.seed, actor_lr=front.settings.actor_lr,
                               init_scale=front.settings.init_scale)
    return fresh.grow_until_unbeaten(
        front, batch, args.tolerance, args.max_rounds, args.continuation, log=print,
        on_round=lambda grown: ref.write_reference(grown, args.out))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", nargs="+", default=list(ref.REFERENCE_NETWORKS))
    parser.add_argument("--polish", nargs="*", type=Path,
                        default=sorted(RESULTS.glob("kappa-samples-thetas-*.npz")))
    parser.add_argument("--retrain", nargs="*", type=Path, default=[])
    parser.add_argument("--polish-iterations", type=int, default=400)
    parser.add_argument("--starts", type=int, default=48, help="random starts per fresh round")
    parser.add_argument("--solvers", nargs="+", default=["mgda", "scalarized"])
    parser.add_argument("--continuation", type=int, default=96,
                        help="continuation ascents per fresh round")
    parser.add_argument("--iterations", type=int, default=400, help="exact steps per ascent")
    parser.add_argument("--record-every", type=int, default=20)
    parser.add_argument("--seed", type=int, default=100, help="first seed of the fresh rounds")
    parser.add_argument("--tolerance", type=float, default=0.005)
    parser.add_argument("--max-rounds", type=int, default=20)
    parser.add_argument("--check", action="store_true",
                        help="only print the least gaps of the held-out check "
                             "(fresh.HELD_OUT) to the fronts in --base; writes nothing")
    parser.add_argument("--base", type=Path, default=ref.PACKAGED_DIR,
                        help="the folder of the fronts to grow (default: the shipped ones)")
    parser.add_argument("--out", type=Path, default=ref.PACKAGED_DIR)
    args = parser.parse_args(argv)
    for network in args.networks:
        began = time.perf_counter()
        env = netmorl.make("robot-paths-v0", network=network)
        name = ref.reference_filename("robot-paths-v0", env.kwargs)
        front = ref.ReferenceFront.from_json(json.loads((args.base / name).read_text()))
        if args.check:
            gaps = fresh.held_out_gaps(env, front)
            print(f"{network}: held-out check (seed {fresh.HELD_OUT.seed}, "
                  f"{fresh.HELD_OUT.starts} starts), least gap "
                  + ", ".join(f"{solver} {gap:.4f}" for solver, gap in gaps.items()))
            continue
        grown = grow(front, network, args)
        took = time.perf_counter() - began
        print(fresh.rounds_summary(grown))
        if grown is front and (args.out / name).is_file():
            print(f"{network}: unchanged ({len(front.points)} points), {took:.0f} s")
            continue
        path = ref.write_reference(grown, args.out)
        print(f"{network}: {len(front.points)} → {len(grown.points)} points → {path}, "
              f"{took:.0f} s")


if __name__ == "__main__":
    main()
