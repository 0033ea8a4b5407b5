"""Algorithms: GT-MOAC and the baselines it is measured against.

Every algorithm is an :class:`~netmorl.algos.registry.Algorithm` (``init(key, env, cfg) ->
state``, ``bind(env, cfg)`` giving the pure ``update(state, key) -> (state, metrics)``, a
frozen ``Config`` and its ``PRESETS``), named in :data:`ALGORITHMS`; the runner
(:mod:`netmorl.algos.runner`) trains any of them. ``gtmoac``, ``moac`` and ``central`` also
offer the runner's ``train`` (and, the traceable ones, ``make_train``) bound to themselves.

Adding an algorithm: write ``netmorl/algos/<name>.py`` defining ``ALGORITHM = Algorithm(name=
"<name>", ...)`` and add ``"<name>": "netmorl.algos.<name>"`` to the table of
:data:`~netmorl.algos.registry.ALGORITHMS`; ``netmorl train --algo <name>`` then runs it, with
no change to the CLI. An algorithm defined elsewhere is added with
``ALGORITHMS.register(algorithm)``.
"""

from __future__ import annotations

from netmorl.algos.registry import ALGORITHMS, Algorithm, Update, get

__all__ = ["ALGORITHMS", "Algorithm", "Update", "get"]
