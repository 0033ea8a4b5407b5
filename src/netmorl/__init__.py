"""netmorl: multi-objective multi-agent reinforcement learning on networks.

The graph-truncated multi-objective actor-critic (GT-MOAC), networked multi-objective
environments, exact evaluators, centralized baselines and an experiment runner.
"""

from importlib.metadata import PackageNotFoundError, version

from netmorl import graphs
from netmorl.envs import make, registry

try:
    __version__ = version("netmorl")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+local"

__all__ = ["__version__", "graphs", "make", "registry"]
