"""Public names of a package imported when first used (module ``__getattr__``, PEP 562).

A package's ``__init__`` declares ``{name: module}`` and gets the ``__getattr__`` and
``__dir__`` that import ``module`` on the first look-up of ``name`` (``name`` is then the
module itself where the module is ``<package>.<name>``, else its attribute ``name``), so
importing the package costs nothing until a name is used. The package repeats the imports
under ``if TYPE_CHECKING`` for type checkers and for the import-cycle test.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from typing import Any

__all__ = ["lazy_attributes"]


def lazy_attributes(
    package: str, names: Mapping[str, str], public: Iterable[str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` of ``package`` for its lazily imported ``names``
    (``{"RobotPaths": "netmorl.envs.robot_paths", ...}``); ``public`` is its ``__all__``."""
    listed = sorted(set(public) | set(names))

    def __getattr__(name: str) -> Any:
        if name not in names:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module = importlib.import_module(names[name])
        value = module if module.__name__ == f"{package}.{name}" else getattr(module, name)
        vars(importlib.import_module(package))[name] = value  # the next look-up is direct
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(importlib.import_module(package))) | set(listed))

    return __getattr__, __dir__
