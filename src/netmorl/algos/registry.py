"""The algorithm protocol, and the registry that names every algorithm.

An algorithm is an :class:`Algorithm`: a pair of pure functions in the manner of an
optimizer's ``init``/``update`` pair, plus its configuration::

    state = algorithm.init(key, env, cfg)            # State: NamedTuple, state.theta [n, S, A]
    update = algorithm.bind(env, cfg)                # an Update, pure
    state, metrics = update(state, key)              # metrics: dict of arrays

``cfg`` is an instance of ``algorithm.Config`` (a frozen dataclass), usually
``algorithm.preset(name, **overrides)``. Everything that runs an algorithm (the runner in
:mod:`netmorl.algos.runner`, :func:`netmorl.experiments.run_store.run`, sweeps, studies, the CLI's
``--algo``) sees only this protocol and :data:`ALGORITHMS`.

Adding an algorithm is one file and one line: a module that defines ``ALGORITHM =
Algorithm(...)``, and its name and module path in :data:`ALGORITHMS`'s table below (or, from
outside the package, ``ALGORITHMS.register(my_algorithm)``).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Iterator, Mapping
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:
    import jax

    from netmorl.envs.base import NetworkedEnv

__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "Registry",
    "Update",
    "check_int",
    "check_preference",
    "get",
    "is_real",
]

Metrics = dict[str, Any]


class Update(NamedTuple):
    """An algorithm's iteration for one environment and config: ``update(state, key) ->
    (state, metrics)``, pure.

    Attributes:
        apply: ``apply(tables, state, key) -> (state, metrics)``, the iteration itself; pure
            and, for a :attr:`Algorithm.traceable` algorithm, traceable by ``jax.jit``.
        tables: the static arrays ``apply`` reads (a pytree, ``()`` for none). They are an
            argument of ``apply`` rather than captured, so that compiled code takes them as
            inputs instead of embedding them as constants (at large n an embedded ``[n, ·]``
            constant costs compile memory several times its size).
        constants: metrics known without running (exact counts such as the ``comm_*``
            numbers), added to every metrics row by the runner, outside compiled code, so
            that they stay exact integers at any n.
    """

    apply: Callable[[Any, Any, jax.Array], tuple[Any, Metrics]]
    tables: Any = ()
    constants: Mapping[str, float] = {}

    def __call__(self, state: Any, key: jax.Array) -> tuple[Any, Metrics]:
        """One iteration: ``apply(tables, state, key)`` (``constants`` not included)."""
        return self.apply(self.tables, state, key)


class Algorithm(NamedTuple):
    """One algorithm as everything that runs it sees it.

    Attributes:
        name: the registry name (``--algo``).
        title: the name in messages (``GT-MOAC``).
        Config: the frozen config dataclass.
        PRESETS: named configurations; ``default`` is what runs when no preset is named.
        init: ``init(key, env, cfg) -> State``; ``State`` a NamedTuple whose ``theta`` is the
            ``[n, S, A]`` policy logits (or whose policy :attr:`policy_table` tabulates).
        bind: ``bind(env, cfg) -> Update``: the pure iteration for ``env`` under ``cfg``.
        traceable: ``True`` when ``init`` and ``Update.apply`` are JAX-traceable (the runner
            then compiles chunks of iterations into one ``lax`` loop); ``False`` for an
            iteration of host code (NumPy float64), which the runner calls once per iteration.
        driver: None, or a loop of its own with the signature and contract of
            :func:`netmorl.algos.runner.train_loop`, for an algorithm whose iterations run
            inside a peer library's loop (MOMAland's MOMAPPO); runs then call it instead.
        policy_table: None (the policy is ``state.theta``), or ``policy_table(state, env) ->
            [n, S, A]`` logits, for a state whose policy is not a table (a network): what
            the exact evaluations read.
        sampled_policy: None, or ``sampled_policy(state, env, cfg) -> policy`` with
            ``policy(key, obs [B, n, d]) -> actions [B, n(, k)]``, for an algorithm that acts
            on observations: what the Monte Carlo measures of an environment without an
            exact evaluator run (:func:`netmorl.experiments.run_store.sampled_measures_of`).
    """

    name: str
    title: str
    Config: type
    PRESETS: dict[str, Any]
    init: Callable[[jax.Array, NetworkedEnv, Any], Any]
    bind: Callable[[NetworkedEnv, Any], Update]
    traceable: bool = True
    driver: Callable[..., tuple[Any, list[dict[str, Any]]]] | None = None
    policy_table: Callable[[Any, Any], Any] | None = None
    sampled_policy: Callable[[Any, Any, Any], Callable[..., Any]] | None = None

    def theta(self, state: Any, env: Any) -> Any:
        """The ``[n, S, A]`` policy logits of ``state`` (:attr:`policy_table`, else
        ``state.theta``)."""
        if self.policy_table is None:
            return state.theta
        return self.policy_table(state, env)

    def preset(self, name: str, **overrides: Any) -> Any:
        """A preset with some fields replaced, e.g. ``preset("default", batch_size=64)``; a
        list value becomes a tuple (the configs' sequence fields are tuples).

        Raises:
            ValueError: unknown preset or field name, or an invalid value.
        """
        if name not in self.PRESETS:
            raise ValueError(
                f"unknown {self.title} preset {name!r}; choose one of {sorted(self.PRESETS)}"
            )
        fields = {f.name for f in dataclasses.fields(self.Config)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise ValueError(
                f"unknown {self.title} config field(s) {unknown}; fields are {sorted(fields)}"
            )
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
        return dataclasses.replace(self.PRESETS[name], **values)


class Registry(Mapping[str, Algorithm]):
    """Algorithms by name. A built-in algorithm is imported when first looked up, so that
    listing the names (the CLI's help) imports no algorithm."""

    def __init__(self, modules: Mapping[str, str]) -> None:
        self._modules = dict(modules)
        self._loaded: dict[str, Algorithm] = {}

    def __getitem__(self, name: str) -> Algorithm:
        if name not in self._loaded:
            if name not in self._modules:
                raise KeyError(name)
            algorithm = importlib.import_module(self._modules[name]).ALGORITHM
            if not isinstance(algorithm, Algorithm) or algorithm.name != name:
                raise TypeError(f"{self._modules[name]}.ALGORITHM is not the algorithm {name!r}")
            self._loaded[name] = algorithm
        return self._loaded[name]

    def __contains__(self, name: object) -> bool:
        return name in self._modules or name in self._loaded

    def __iter__(self) -> Iterator[str]:
        return iter({**self._modules, **self._loaded})

    def __len__(self) -> int:
        return len({**self._modules, **self._loaded})

    def register(self, algorithm: Algorithm) -> None:
        """Add ``algorithm`` under its name (``ValueError`` if the name is taken)."""
        if not isinstance(algorithm, Algorithm):
            raise ValueError(f"expected an Algorithm, got {type(algorithm).__name__}")
        if algorithm.name in self:
            raise ValueError(f"an algorithm named {algorithm.name!r} is registered already")
        self._loaded[algorithm.name] = algorithm

    def unregister(self, name: str) -> None:
        """Remove an algorithm added by :meth:`register`."""
        if name in self._modules:
            raise ValueError(f"{name!r} is built in and cannot be removed")
        del self._loaded[name]


#: Every algorithm by name, each built-in one in the module that defines its ``ALGORITHM``.
ALGORITHMS = Registry({
    "gtmoac": "netmorl.algos.gtmoac",
    "moac": "netmorl.algos.moac",
    "central": "netmorl.algos.central",
    "momappo": "netmorl.algos.momappo",
    "neural": "netmorl.algos.neural",
})


def get(name: str) -> Algorithm:
    """The algorithm of a name (``ValueError`` naming the choices for an unknown one)."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {list(ALGORITHMS)}")
    return ALGORITHMS[name]


# ---- checks the configs share --------------------------------------------------------------
def is_real(value: Any) -> bool:
    """``value`` is a real number (an int or float, NumPy's too), not a bool."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def check_preference(pref: Any) -> None:
    """``pref`` is None or a non-empty tuple of finite, non-negative numbers, not all zero
    (a ``ValueError`` naming it otherwise)."""
    if pref is None:
        return
    if not isinstance(pref, tuple) or not pref or not all(is_real(p) for p in pref):
        raise ValueError(f"preference must be a non-empty tuple of numbers, got {pref!r}")
    arr = np.asarray(pref, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0) or arr.sum() <= 0:
        raise ValueError(
            f"preference must be finite, non-negative and not all zero, got {list(pref)}"
        )


def check_int(name: str, value: Any, minimum: int) -> None:
    """``ValueError`` naming ``name`` unless ``value`` is an integer ``>= minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
