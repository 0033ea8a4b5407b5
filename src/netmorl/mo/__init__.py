"""Multi-objective tools: min-norm (MGDA) weights, Pareto-stationarity, Pareto filtering,
hypervolume, IGD and preference weights (docs/method.md eq. (G.12)).

Convention: objectives are maximised unless a function takes ``maximize=False``.
"""

from netmorl.mo.min_norm import min_norm_weights, min_norm_weights_np, pareto_stationarity
from netmorl.mo.pareto import (
    dominates,
    epsilon_additive,
    hypervolume,
    igd,
    non_dominated,
    pareto_front,
    preference_vectors,
    random_simplex,
    simplex_grid,
)

__all__ = [
    "dominates",
    "epsilon_additive",
    "hypervolume",
    "igd",
    "min_norm_weights",
    "min_norm_weights_np",
    "non_dominated",
    "pareto_front",
    "pareto_stationarity",
    "preference_vectors",
    "random_simplex",
    "simplex_grid",
]
