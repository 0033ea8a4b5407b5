"""The per-row cost of the GT-MOAC critic's sums, in every formulation measured, and the
ceiling that the best one and the memory bandwidth put on training.

A TD pass of the linear critic (:mod:`netmorl.algos.features`) is, per agent-step and per
sparse feature column, one gather of an ``M``-float row of the weight table and one
scatter-add of an ``M``-float row into the accumulator (the TD sums). This script times
them in the critic's own layout (feature-major table ``[D·n, M]``, one column's rows
contiguous over agents, one scan step per time step over the batch's episodes), with the
``default`` preset's real column widths on the benchmark's robot-paths network, and times
the other ways of computing the same TD sums beside the row scatter (each gives the same
sums; ``tests/test_primitives.py``):

* ``row_scatter``: one 1-D scatter-add of ``[B·n, M]`` rows per column and step (what the
  critic runs, :mod:`netmorl.kernels.columns`);
* ``dense_compare``: per column, the agents on the vector lanes, each of the column's ``K``
  local values compared with every sample's index and the TD error added where it matches
  (``[K, M, n]`` accumulators, episodes unrolled): no indexed memory access at all, ``K``
  times the arithmetic;
* ``sorted_segments``: the batch's rows sorted once per iteration (``argsort``), then per
  pass the values permuted into that order and ``segment_sum(indices_are_sorted=True)``;
  its per-row cost counts the sort shared over the passes and the count pass;
* ``one_hot_matmul``: per column, the one-hot ``[H·B, K, n]`` contracted with the TD errors
  ``[H·B, M, n]`` over the samples (a dot batched over agents);
* ``blocked_reduction``: the compare-and-accumulate of ``dense_compare`` as one reduction
  over all ``H·B`` samples, one block of :data:`REDUCTION_BLOCK` agents at a time (a
  ``lax.map`` over blocks: a block's accumulators and samples stay in cache).

The fastest formulation bounds the critic, and through it training:

    critic_s ≥ (passes · (gather + scatter) + scatter) · F' · B·H·n

and the bytes it moves bound it again: per agent-step and sparse column, a pass reads a
4-byte row index and an ``M``-float row (the gather) and a 4-byte index, ``M`` floats of TD
error and reads and writes ``M`` floats of the accumulator (the scatter); the count pass
reads an index and reads and writes one float. Divided by the memory bandwidth measured
here (a streaming read of a 256 MB array, and a copy of it), that is the fewest seconds any
formulation that moves those bytes through memory can take. Everything else in an
iteration (sampling, the actor, the Pareto step) only lowers the bounds further.

    python -m benchmarks.primitives                     # n = 10^4
    python -m benchmarks.primitives --agents 100000 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from benchmarks.throughput import BATCH_SIZE, machine_info, robot_network

__all__ = [
    "FORMULATIONS",
    "Layout",
    "REDUCTION_BLOCK",
    "bandwidth_gb_per_s",
    "blocked_reduction",
    "bytes_per_agent_step",
    "critic_layout",
    "dense_compare",
    "main",
    "measure",
    "one_hot_matmul",
    "row_scatter",
    "sort_rows",
    "sorted_segments",
    "table_sums",
]

#: Agents per block of :func:`blocked_reduction` (8, 16 and 1000 measured at 10^4: 16 the
#: fastest, within 1 % of 8; 1000 five times slower).
REDUCTION_BLOCK = 16

#: Floats of the arrays that the bandwidth is measured on (2^26 float32: 256 MB).
BANDWIDTH_FLOATS = 2**26


class Layout(NamedTuple):
    """A batch in the critic's layout, with random local indices of the real widths.

    Attributes:
        local: ``[H, B, F', n]`` int32, column k's local index in ``[0, widths[k])``.
        rows: ``[H, B, F', n]`` int32, its row of the feature-major table,
            ``(offsets[k] + local) · n + i``.
        values: ``[H, B, n, M]`` float32, the TD errors.
        values_t: ``[H, B, M, n]``, the same agents-last (the dense forms' lanes).
        table: ``[D·n, M]`` float32, weights to gather from.
        widths, offsets: ``[F']`` static ints, each sparse column's width and first feature.
        dim: D, features per agent (sparse columns and the rest).
    """

    local: Any
    rows: Any
    values: Any
    values_t: Any
    table: Any
    widths: tuple[int, ...]
    offsets: tuple[int, ...]
    dim: int


def column_widths(offsets: np.ndarray, dim: int, columns: np.ndarray) -> tuple[int, ...]:
    """Width of each of ``columns`` from one agent's column ``offsets`` ``[F]``: the distance
    to the next column's first feature (or to ``dim``)."""
    starts = np.unique(np.append(offsets, dim))
    return tuple(int(starts[np.searchsorted(starts, offsets[c], side="right")] - offsets[c])
                 for c in columns)


def critic_layout(n: int, seed: int = 0, horizon: int | None = None,
                  batch: int = BATCH_SIZE) -> Layout:
    """Random inputs of the critic's sums at n agents on the benchmark's robot-paths network
    (:func:`benchmarks.throughput.robot_network`), the ``default`` preset's feature map."""
    import jax
    import jax.numpy as jnp

    from netmorl.algos import features, gtmoac
    from netmorl.envs import RobotPaths

    spec = RobotPaths(network=robot_network(n)).spec
    cfg = gtmoac.preset("plain", batch_size=batch)
    fmap = features.make_feature_map(spec, cfg.kappa, cfg.features, cfg.step_features)
    columns = features.sparse_columns(fmap)
    offsets_all = np.asarray(fmap.offset)[0]
    widths = column_widths(offsets_all, fmap.num_features, columns)
    offsets = tuple(int(offsets_all[c]) for c in columns)
    horizon = spec.horizon if horizon is None else horizon
    m = spec.num_objectives
    keys = jax.random.split(jax.random.key(seed), len(widths) + 2)
    local = jnp.stack([jax.random.randint(keys[k], (horizon, batch, n), 0, w, jnp.int32)
                       for k, w in enumerate(widths)], axis=2)
    rows = ((local + jnp.asarray(offsets, jnp.int32)[:, None]) * n
            + jnp.arange(n, dtype=jnp.int32))
    values = jax.random.normal(keys[-2], (horizon, batch, n, m), jnp.float32)
    table = jax.random.normal(keys[-1], (fmap.num_features * n, m), jnp.float32)
    return Layout(local, rows, values, jnp.swapaxes(values, -1, -2), table, widths, offsets,
                  fmap.num_features)


# ---- the TD sums, four ways ------------------------------------------------------------------
def row_scatter(layout: Layout) -> Any:
    """``table[rows[t, b, k, i]] += values[t, b, i]`` over every step, episode and column:
    one 1-D scatter-add per column in a scan over t → ``[D·n, M]``."""
    import jax
    import jax.numpy as jnp

    m = layout.values.shape[-1]
    rows_count = layout.dim * layout.values.shape[2]

    def step(acc: Any, xs: tuple[Any, Any]) -> tuple[Any, None]:
        rows_t, values_t = xs  # [B, F', n], [B, n, M]
        flat = values_t.reshape(-1, m)
        for k in range(len(layout.widths)):
            acc = acc.at[rows_t[:, k].reshape(-1)].add(flat)
        return acc, None

    init = jnp.zeros((rows_count, m), jnp.float32)
    return jax.lax.scan(step, init, (layout.rows, layout.values))[0]


def dense_compare(layout: Layout) -> list[Any]:
    """The same sums without indexing: per column ``k``, ``acc_k[s, :, i] = Σ_{t,b}
    [local[t, b, k, i] = s] · values_t[t, b, :, i]`` for every ``s < widths[k]``, agents on
    the lanes, episodes unrolled → one ``[widths[k], M, n]`` per column."""
    import jax
    import jax.numpy as jnp

    m, n = layout.values_t.shape[-2:]
    batch = layout.values_t.shape[1]

    def step(accs: list[Any], xs: tuple[Any, Any]) -> tuple[list[Any], None]:
        local_t, values_t = xs  # [B, F', n], [B, M, n]
        out = []
        for k, width in enumerate(layout.widths):
            values = jnp.arange(width, dtype=local_t.dtype)[:, None]
            acc = accs[k]
            for b in range(batch):
                hit = (local_t[b, k][None, :] == values)[:, None, :]  # [K, 1, n]
                acc = acc + jnp.where(hit, values_t[b][None], 0.0)
            out.append(acc)
        return out, None

    init = [jnp.zeros((w, m, n), jnp.float32) for w in layout.widths]
    return jax.lax.scan(step, init, (layout.local, layout.values_t))[0]


def sort_rows(layout: Layout) -> tuple[Any, Any]:
    """The batch's rows flattened in ``[H, B, F', n]`` order and sorted once: ``(order,
    sorted_rows)``, each ``[H·B·F'·n]``."""
    import jax.numpy as jnp

    flat = layout.rows.reshape(-1)
    order = jnp.argsort(flat)
    return order, flat[order]


def sorted_segments(layout: Layout, order: Any, sorted_rows: Any) -> Any:
    """One pass of the TD sums on rows sorted by :func:`sort_rows`: each sample's values
    repeated for its F' columns, put in the sorted order and summed by a sorted
    ``segment_sum`` → ``[D·n, M]``."""
    import jax
    import jax.numpy as jnp

    horizon, batch, n, m = layout.values.shape
    columns = len(layout.widths)
    repeated = jnp.broadcast_to(layout.values[:, :, None], (horizon, batch, columns, n, m))
    return jax.ops.segment_sum(repeated.reshape(-1, m)[order], sorted_rows,
                               num_segments=layout.dim * n, indices_are_sorted=True)


def one_hot_matmul(layout: Layout) -> list[Any]:
    """Per column, ``one_hot(local)`` ``[H·B, K, n]`` contracted with ``values_t``
    ``[H·B, M, n]`` over the samples (batched over agents) → ``[widths[k], M, n]``."""
    import jax
    import jax.numpy as jnp

    horizon, batch, m, n = layout.values_t.shape
    local = layout.local.reshape(horizon * batch, len(layout.widths), n)
    values = layout.values_t.reshape(horizon * batch, m, n)
    return [jnp.einsum("tkn,tmn->kmn", jax.nn.one_hot(local[:, k], w, axis=1), values)
            for k, w in enumerate(layout.widths)]


def blocked_reduction(layout: Layout, block: int = REDUCTION_BLOCK) -> list[Any]:
    """:func:`dense_compare`'s sums as one reduction per block of ``block`` agents: per column
    ``k``, ``Σ_s [local[s, k, i] = v] · values_t[s, :, i]`` over the ``H·B`` samples at once
    (agents padded to a multiple of ``block`` with indices that match nothing) →
    ``[widths[k], M, n]`` per column."""
    import jax
    import jax.numpy as jnp

    horizon, batch, columns, n = layout.local.shape
    m = layout.values_t.shape[2]
    blocks = -(-n // block)
    pad = blocks * block - n
    samples = horizon * batch
    local = jnp.pad(layout.local.reshape(samples, columns, n), ((0, 0), (0, 0), (0, pad)),
                    constant_values=-1)
    values = jnp.pad(layout.values_t.reshape(samples, m, n), ((0, 0), (0, 0), (0, pad)))
    local = local.reshape(samples, columns, blocks, block).transpose(2, 0, 1, 3)
    values = values.reshape(samples, m, blocks, block).transpose(2, 0, 1, 3)

    def one_block(xs: tuple[Any, Any]) -> list[Any]:
        loc, val = xs  # [S, F', block], [S, M, block]
        sums = []
        for k, width in enumerate(layout.widths):
            hit = loc[:, k][:, None, None, :] == jnp.arange(width, dtype=loc.dtype)[
                None, :, None, None]  # [S, K, 1, block]
            sums.append(jnp.sum(jnp.where(hit, val[:, None], 0.0), axis=0))  # [K, M, block]
        return sums

    per_block = jax.lax.map(one_block, (local, values))  # each [blocks, K, M, block]
    return [s.transpose(1, 2, 0, 3).reshape(s.shape[1], m, blocks * block)[..., :n]
            for s in per_block]


def table_sums(layout: Layout, per_column: Sequence[Any]) -> Any:
    """``[D·n, M]`` table rows of per-column sums ``[widths[k], M, n]`` (the dense forms'
    output in the row scatter's layout; the rows no sparse column owns stay 0)."""
    import jax.numpy as jnp

    m, n = layout.values_t.shape[-2:]
    table = jnp.zeros((layout.dim, n, m), jnp.float32)
    for offset, sums in zip(layout.offsets, per_column, strict=True):
        table = table.at[offset:offset + sums.shape[0]].add(jnp.swapaxes(sums, 1, 2))
    return table.reshape(layout.dim * n, m)


#: The formulations of the TD sums that :func:`measure` times, by name.
FORMULATIONS: tuple[str, ...] = ("row_scatter", "dense_compare", "sorted_segments",
                                 "one_hot_matmul", "blocked_reduction")


# ---- timing --------------------------------------------------------------------------------
def _median_s(fn: Callable[..., Any], args: Sequence[Any], repeats: int) -> float:
    import jax

    compiled = jax.jit(fn).lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    samples = []
    for _ in range(repeats):
        started = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        samples.append(time.perf_counter() - started)
    return statistics.median(samples)


def _time_on_arrays(fn: Callable[..., Any], layout: Layout, repeats: int,
                    extra: Sequence[Any] = ()) -> float:
    """:func:`_median_s` of ``fn(layout, *extra)`` with the layout's arrays and ``extra``
    passed as arguments (not embedded as constants); its sizes stay static."""
    arrays = (layout.local, layout.rows, layout.values, layout.values_t, layout.table)

    def call(*args: Any) -> Any:
        traced = layout._replace(local=args[0], rows=args[1], values=args[2], values_t=args[3],
                                 table=args[4])
        return fn(traced, *args[len(arrays):])

    return _median_s(call, (*arrays, *extra), repeats)


def bandwidth_gb_per_s(repeats: int = 7, floats: int = BANDWIDTH_FLOATS) -> dict[str, float]:
    """Memory bandwidth of this machine as XLA sees it, GB/s: ``read`` (a sum of a
    ``floats``-long float32 array, 4 bytes per float) and ``copy`` (``2·x``, 8 bytes per
    float: a read and a write)."""
    import jax.numpy as jnp

    x = jnp.ones((floats // 1024, 1024), jnp.float32)
    read_s = _median_s(lambda a: jnp.sum(a, axis=0), (x,), repeats)
    copy_s = _median_s(lambda a: 2.0 * a, (x,), repeats)
    return {"read": 4 * floats / read_s / 1e9, "copy": 8 * floats / copy_s / 1e9}


def bytes_per_agent_step(columns: int, passes: int, m: int) -> int:
    """Bytes that the row formulation moves per agent-step: per sparse column, each pass's
    gather (a 4-byte index and an ``M``-float row) and scatter (a 4-byte index, ``M`` floats
    of TD error, ``M`` floats of the accumulator read and written), and the count pass (an
    index, one float read and written)."""
    gather = 4 + 4 * m
    scatter = 4 + 4 * m + 8 * m
    counts = 4 + 8
    return columns * (passes * (gather + scatter) + counts)


def measure(n: int, repeats: int = 7, seed: int = 0,
            bandwidth_floats: int = BANDWIDTH_FLOATS) -> dict[str, Any]:
    """Nanoseconds per row of the critic's gather and of each formulation of its TD sums at
    n agents, the memory bandwidth (:func:`bandwidth_gb_per_s` on ``bandwidth_floats``),
    and the training ceilings they imply for the ``default`` preset with B = 8."""
    from netmorl.algos import gtmoac

    cfg = gtmoac.preset("plain", batch_size=BATCH_SIZE)
    layout = critic_layout(n, seed)
    horizon, batch, columns, _ = layout.rows.shape
    m = layout.values.shape[-1]
    agent_steps = horizon * batch * n
    updates = agent_steps * columns

    def gather(table: Any, rows: Any) -> Any:
        import jax
        import jax.numpy as jnp

        def step(total: Any, rows_t: Any) -> tuple[Any, None]:
            for k in range(columns):
                total = total + table[rows_t[:, k].reshape(-1)].reshape(batch, n, m)
            return total, None

        return jax.lax.scan(step, jnp.zeros((batch, n, m)), rows)[0]

    gather_ns = _median_s(gather, (layout.table, layout.rows), repeats) / updates * 1e9
    order, sorted_rows = sort_rows(layout)
    sort_ns = _time_on_arrays(sort_rows, layout, repeats) / updates * 1e9
    scatter_ns = {
        "row_scatter": _time_on_arrays(row_scatter, layout, repeats),
        "dense_compare": _time_on_arrays(dense_compare, layout, repeats),
        "sorted_segments": _time_on_arrays(sorted_segments, layout, repeats,
                                           (order, sorted_rows)),
        "one_hot_matmul": _time_on_arrays(one_hot_matmul, layout, repeats),
        "blocked_reduction": _time_on_arrays(blocked_reduction, layout, repeats),
    }
    scatter_ns = {name: s / updates * 1e9 for name, s in scatter_ns.items()}
    # One sort serves the critic's passes and its count pass.
    scatter_ns["sorted_segments"] += sort_ns / (cfg.critic_passes + 1)
    best = min(scatter_ns, key=scatter_ns.__getitem__)
    # Counts scatter one float per row; bound it by the M-float scatter's cost.
    critic_floor_s = (cfg.critic_passes * (gather_ns + scatter_ns[best]) + scatter_ns[best]) \
        * columns * agent_steps * 1e-9
    bandwidth = bandwidth_gb_per_s(repeats, bandwidth_floats)
    moved = bytes_per_agent_step(columns, cfg.critic_passes, m)
    fastest = max(bandwidth.values())
    return {
        "n": n,
        "load_average": list(os.getloadavg()),
        "sparse_columns": columns,
        "column_widths": list(layout.widths),
        "feature_dim": layout.dim,
        "critic_passes": cfg.critic_passes,
        "gather_ns_per_row": gather_ns,
        "scatter_ns_per_row": scatter_ns["row_scatter"],
        "td_sums_ns_per_row": scatter_ns,
        "sort_ns_per_row": sort_ns,
        "best_td_sums": best,
        "critic_floor_s": critic_floor_s,
        "train_ceiling_agent_steps_per_s": agent_steps / critic_floor_s,
        "bandwidth_gb_per_s": bandwidth,
        "bytes_per_agent_step": moved,
        "bandwidth_ceiling_agent_steps_per_s": fastest * 1e9 / moved,
    }


def describe(result: dict[str, Any]) -> str:
    """The measurement as a few lines of text."""
    sums = ", ".join(f"{name} {ns:.2f}" for name, ns in result["td_sums_ns_per_row"].items())
    bw = result["bandwidth_gb_per_s"]
    return "\n".join([
        f"n = {result['n']} (load {result['load_average'][0]:.1f}): gather "
        f"{result['gather_ns_per_row']:.2f} ns/row; TD sums ns/row: {sums} (sort "
        f"{result['sort_ns_per_row']:.2f} ns/row once per iteration)",
        f"best: {result['best_td_sums']}: critic >= {result['critic_floor_s']:.3f} s per "
        f"iteration ({result['sparse_columns']} columns, {result['critic_passes']} passes), "
        f"training <= {result['train_ceiling_agent_steps_per_s']:.3g} agent-steps/s",
        f"bandwidth: read {bw['read']:.1f} GB/s, copy {bw['copy']:.1f} GB/s; "
        f"{result['bytes_per_agent_step']} bytes per agent-step: training <= "
        f"{result['bandwidth_ceiling_agent_steps_per_s']:.3g} agent-steps/s from memory",
    ])


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.primitives",
                                     description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", default=None, help="write the numbers here")
    args = parser.parse_args(argv)
    if args.agents < 1:
        parser.error(f"--agents must be >= 1, got {args.agents}")
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    result = {"machine": machine_info(), **measure(args.agents, args.repeats)}
    print(describe(result))
    if args.json is not None:
        with open(args.json, "w") as handle:
            handle.write(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
