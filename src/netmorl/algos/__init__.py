"""Algorithms: GT-MOAC and the baselines it is measured against.

Each module (``gtmoac``, ``moac``, ``central``) exposes a frozen ``Config`` dataclass, a
``State`` NamedTuple (``state.theta``: ``[n, S, A]`` policy logits), ``init(key, env, cfg)``,
``make_update(env, cfg)`` returning a jitted ``update(state, key) -> (state, metrics)``, and
``train(key, env, cfg, iterations, ...)`` built on :func:`netmorl.algos.runner.train_loop`.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["ALGORITHMS", "get"]

ALGORITHMS: tuple[str, ...] = ("gtmoac", "moac", "central", "momappo")


def get(name: str) -> ModuleType:
    """The module of an algorithm by name (``"gtmoac"``, ``"moac"``, ``"central"``,
    ``"momappo"``)."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {list(ALGORITHMS)}")
    return importlib.import_module(f"netmorl.algos.{name}")
