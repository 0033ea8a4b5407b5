"""Environment arguments declared once: a frozen dataclass per environment.

Each built-in environment class names its arguments' dataclass as ``Arguments``; every
field is declared with :func:`netmorl.config.documented` (default and one-line
documentation), its type says what values it takes (``Literal`` for choices)::

    @dataclass(frozen=True)
    class RobotPathsArguments:
        network: str = documented("3-3-2", "Layer sizes joined by dashes.")

Everything else is read from the fields: :func:`netmorl.make` and the constructor refuse an
unknown key or a value of the wrong type (:func:`check`), ``--env-arg KEY=VALUE`` parses
VALUE with the field's type (:func:`parse_value`), and ``netmorl envs``, ``--help`` and the
docs list the fields with their documentation. The environment still checks ranges and
relations between values (a positive horizon, a square grid) where it builds its tables.
"""

from __future__ import annotations

import numbers
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any, Literal, TypeVar, Union

import numpy as np

from netmorl.config import ConfigField, config_fields, json_or_text, parse_field_value, type_text

__all__ = [
    "arguments_class",
    "check",
    "describe",
    "fields",
    "fits",
    "parse_value",
    "untyped_value",
]

A = TypeVar("A")


def arguments_class(constructor: Any) -> type | None:
    """The ``Arguments`` dataclass that ``constructor`` declares, or None (a user's plain
    constructor)."""
    cls = getattr(constructor, "Arguments", None)
    return cls if isinstance(cls, type) else None


def fields(arguments_cls: type) -> dict[str, ConfigField]:
    """The declared arguments: name → type, default and documentation."""
    return config_fields(arguments_cls)


def check(arguments_cls: type[A], kwargs: Mapping[str, Any], env_id: str) -> A:
    """``arguments_cls(**kwargs)`` after checking every key and the type of every value.

    Raises:
        ValueError: one line: ``unknown argument 'speed' for robot-paths-v0; it takes
            network, …``, ``unknown topology 'torus' for epidemic-v0; choose one of [...]``
            or ``bad horizon 'ten' for epidemic-v0: expected int``.
    """
    declared = fields(arguments_cls)
    unknown = sorted(set(kwargs) - set(declared))
    if unknown:
        names = ", ".join(repr(k) for k in unknown)
        raise ValueError(
            f"unknown argument{'s' if len(unknown) > 1 else ''} {names} for {env_id}; "
            f"it takes {', '.join(declared)}"
        )
    for name, value in kwargs.items():
        field = declared[name]
        if not fits(value, field.type):
            raise ValueError(_bad_value(env_id, field, value))
    return arguments_cls(**kwargs)


def _bad_value(env_id: str, field: ConfigField, value: Any) -> str:
    if typing.get_origin(field.type) is Literal:
        return (f"unknown {field.name} {value!r} for {env_id}; choose one of "
                f"{list(field.choices)}")
    return f"bad {field.name} {value!r} for {env_id}: expected {describe(field.type)}"


def describe(tp: Any) -> str:
    """An argument's type in words: ``int | None``, ``ring|grid``, ``list of float``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (Union, types.UnionType):
        return " | ".join(describe(option) for option in args)
    if origin in (tuple, list, Sequence) and args and (len(args) == 1 or args[1] is Ellipsis):
        inner = describe(args[0])
        return f"list of ({inner})" if "|" in inner else f"list of {inner}"
    return type_text(tp)


def fits(value: Any, tp: Any) -> bool:
    """Whether a Python value fits an argument's type: numpy scalars count as numbers and
    lists, tuples and arrays as sequences; a ``bool`` is not a number."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return True
    if tp is type(None):
        return value is None
    if origin in (Union, types.UnionType):
        return any(fits(value, option) for option in args)
    if origin is Literal:
        return any(type(value) is type(option) and value == option for option in args)
    if tp is bool:
        return isinstance(value, bool | np.bool_)
    if tp is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if tp is float:
        return _is_real(value)
    if tp is str:
        return isinstance(value, str)
    if origin in (tuple, list, Sequence) or tp in (tuple, list):
        items = _items(value)
        if items is None:
            return False
        if len(args) == 2 and args[1] is Ellipsis or origin is Sequence:
            return all(fits(item, args[0]) for item in items) if args else True
        if args:
            return len(args) == len(items) and all(map(fits, items, args))
        return True
    return isinstance(tp, type) and isinstance(value, tp)


def _is_real(value: Any) -> bool:
    if isinstance(value, bool | np.bool_):
        return False
    if isinstance(value, numbers.Real):
        return True
    shape = getattr(value, "shape", None)  # a 0-d numpy or JAX array
    return shape == () and np.asarray(value).dtype.kind in "iuf"


def _items(value: Any) -> list[Any] | None:
    """The items of a list, tuple or array (``None`` for anything else, text included)."""
    if isinstance(value, list | tuple):
        return list(value)
    if getattr(value, "ndim", 0) >= 1:
        return list(np.asarray(value).tolist())
    return None


def parse_value(constructor: Any, name: str, text: str) -> Any:
    """The value of ``--env-arg name=text`` for an environment: parsed with the declared
    field's type where the environment declares its arguments (a value that does not fit
    is refused naming it), else by :func:`untyped_value`.

    Raises:
        ValueError: the name is not an argument of the environment, or the text does not
            fit the field's type.
    """
    cls = arguments_class(constructor)
    if cls is None:
        return untyped_value(text)
    declared = fields(cls)
    env_id = getattr(constructor, "env_id", "") or getattr(constructor, "__name__", "")
    if name not in declared:
        raise ValueError(f"unknown argument {name!r} for {env_id}; it takes "
                         f"{', '.join(declared)}")
    field = declared[name]
    try:
        return parse_field_value(name, text, field.type)
    except ValueError:
        raise ValueError(_bad_value(env_id, field, text)) from None


def untyped_value(text: str) -> Any:
    """The value of an argument that declares no type, given as text: JSON where it parses
    (``3``, ``0.5``, ``true``, ``[1, 2]``), a list for comma-separated items
    (``time,energy``), else the text itself (``3-3-2``, ``ring``)."""
    text = text.strip()
    value = json_or_text(text)
    if isinstance(value, str) and "," in value:
        return [json_or_text(item.strip()) for item in value.split(",") if item.strip()]
    return value
