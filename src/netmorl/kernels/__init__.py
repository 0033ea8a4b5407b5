"""The CPU-tuned array kernels of the critic, each beside its slow, obvious reference.

The critic's maths (:mod:`netmorl.algos.features`, docs/method.md eqs. (G.6)–(G.8)) is
gathers of weights at a few active feature indices and scatter-adds of TD errors at them.
How those run fast on XLA:CPU (1-D gathers one feature column at a time, column-major
indices, unrolled or looped columns, dense slabs, chunks of episodes) lives here, behind plain
functions:

* :mod:`netmorl.kernels.columns`: gathers from and scatter-adds into a row table;
* :mod:`netmorl.kernels.batching`: walking a batch a few episodes at a time.

Every kernel takes ``kernel="fast"`` (the tuned form) or ``kernel="reference"`` (one-hot
matrices and einsum for gathers, ``segment_sum`` for scatters), :data:`KERNELS`. A feature
map carries its choice (:class:`~netmorl.algos.features.FeatureMap` ``.kernel``), so code
built on it (a whole GT-MOAC update) runs on the reference kernels by building the map with
``kernel="reference"``, or inside :func:`using`. Both give the same numbers up to float
rounding (``tests/test_kernels.py``).
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator

from netmorl.kernels.batching import (
    CHUNK_ELEMENTS,
    batch_chunk,
    batch_slice,
    over_agent_blocks,
    scan_batch,
    scan_batch_reference,
)
from netmorl.kernels.columns import (
    KERNELS,
    UNROLL_COLUMNS,
    add_rows,
    check_kernel,
    for_columns,
    gather_action_columns,
    gather_columns,
    gather_rows,
    read_rows,
    scatter_columns,
    scatter_rows,
)

__all__ = [
    "CHUNK_ELEMENTS",
    "KERNELS",
    "UNROLL_COLUMNS",
    "add_rows",
    "batch_chunk",
    "batch_slice",
    "check_kernel",
    "default_kernel",
    "for_columns",
    "gather_action_columns",
    "gather_columns",
    "gather_rows",
    "over_agent_blocks",
    "read_rows",
    "scan_batch",
    "scan_batch_reference",
    "scatter_columns",
    "scatter_rows",
    "using",
]

_DEFAULT: contextvars.ContextVar[str] = contextvars.ContextVar("netmorl_kernel", default="fast")


def default_kernel() -> str:
    """The kernel that feature maps built now use unless told otherwise (``"fast"``)."""
    return _DEFAULT.get()


@contextlib.contextmanager
def using(kernel: str) -> Iterator[str]:
    """Feature maps built inside the block default to ``kernel`` (one of :data:`KERNELS`).

    The choice is read when a feature map is built, i.e. when an update or a train function
    is made (``gtmoac.make_train``); a function compiled before keeps its kernels.
    """
    token = _DEFAULT.set(check_kernel(kernel))
    try:
        yield kernel
    finally:
        _DEFAULT.reset(token)
