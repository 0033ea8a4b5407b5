"""Experiments: run specs, the results store, sweeps, the paper's study, plots, fronts.

* :mod:`~netmorl.experiments.spec`: :class:`RunSpec`, what one run is (JSON-able, named);
* :mod:`~netmorl.experiments.store`: atomic writes and careful reads of the store's files;
* :mod:`~netmorl.experiments.run`: :func:`run` one spec into a directory (config.json,
  metrics.csv, checkpoint.npz, summary.json), :func:`load_run` it back,
  resume exactly from the checkpoint;
* :mod:`~netmorl.experiments.sweep`: :func:`sweep` many specs serially, on processes or on
  Ray into one store with ``results.csv``; finished runs are skipped on a re-run;
* :mod:`~netmorl.experiments.study`, :mod:`~netmorl.experiments.front`,
  :mod:`~netmorl.experiments.plots`: the paper's study, Pareto fronts, figures;
* :mod:`~netmorl.experiments.cache`: JAX's persistent compilation cache, which the
  ``netmorl`` command turns on in the user's cache folder.

The functions :func:`netmorl.experiments.run.run` and :func:`netmorl.experiments.sweep.sweep`
share their modules' names, so they are not re-exported here (the modules stay reachable as
``netmorl.experiments.run`` and ``netmorl.experiments.sweep``). The names below are imported
when first used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from netmorl._lazy import lazy_attributes

if TYPE_CHECKING:  # the lazily imported names, for type checkers and the import-cycle test
    from netmorl.experiments.run import RunResult, load_run
    from netmorl.experiments.spec import RunSpec
    from netmorl.experiments.sweep import load_results

__all__ = ["RunResult", "RunSpec", "load_results", "load_run"]

__getattr__, __dir__ = lazy_attributes(__name__, {
    "RunResult": "netmorl.experiments.run",
    "load_run": "netmorl.experiments.run",
    "RunSpec": "netmorl.experiments.spec",
    "load_results": "netmorl.experiments.sweep",
}, __all__)
