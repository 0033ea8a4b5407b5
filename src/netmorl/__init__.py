"""netmorl: multi-objective multi-agent reinforcement learning on networks.

The graph-truncated multi-objective actor-critic (GT-MOAC), networked multi-objective
environments, exact evaluators, centralized baselines and an experiment runner.

The public names are imported when first used, so that ``import netmorl`` and the
``netmorl`` command start without loading JAX, SciPy or networkx before they are needed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from netmorl._lazy import lazy_attributes

if TYPE_CHECKING:  # the lazily imported names, for type checkers and the import-cycle test
    from netmorl import graphs
    from netmorl.envs import make, registry

__version__: str

__all__ = ["__version__", "graphs", "make", "registry"]

_getattr, __dir__ = lazy_attributes(
    __name__, {"graphs": "netmorl.graphs", "make": "netmorl.envs", "registry": "netmorl.envs"},
    __all__,
)


def __getattr__(name: str) -> Any:
    if name != "__version__":
        return _getattr(name)
    from importlib.metadata import PackageNotFoundError, version

    try:
        found = version("netmorl")
    except PackageNotFoundError:  # running from a source tree
        found = "0.0.0+local"
    globals()["__version__"] = found
    return found
