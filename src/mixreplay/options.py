"""Frozen-dataclass configs as argparse options and TOML tables, documented by their fields.

`field_docs` reads the attribute docstrings from the class source; `add_arguments`
turns a config class into argparse options; `from_mapping` builds a config from a
TOML table, refusing unknown keys and wrong types with the key's name.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import types
import typing
from functools import cache
from typing import Any, TypeVar

from mixreplay.errors import MixreplayError

T = TypeVar("T")


class ConfigError(MixreplayError, ValueError):
    """A config value or key is invalid; the message names it."""


@cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each field of a dataclass (inherited ones too)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
        for node, nxt in zip(body, body[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _resolved_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _base_type(tp: Any) -> tuple[Any, bool]:
    """(inner type, optional?) for `X | None`."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _parse_tuple_of_float(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split(",") if x.strip())


def _cli_type(parse: Any, expected: str) -> Any:
    """An argparse `type` whose errors say what is expected, e.g. "expected an integer,
    got '1.5'" (argparse would otherwise show the parser's internal function name)."""

    def convert(text: str) -> Any:
        try:
            return parse(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None

    convert.__name__ = expected
    return convert


_CLI_TYPES = {
    int: _cli_type(int, "an integer"),
    float: _cli_type(float, "a number"),
    tuple: _cli_type(_parse_tuple_of_float, "comma-separated numbers such as 64,64"),
}


def add_arguments(
    parser: argparse.ArgumentParser, cls: type, *, prefix: str = "", defaults: bool = False
) -> None:
    """Add one `--option` per field of `cls`, with the field's docstring as help.

    Options default to None (meaning: not given) unless `defaults` is true, so a
    preset or a TOML file can supply values the command line did not override.
    """
    docs = field_docs(cls)
    hints = _resolved_types(cls)
    for f in dataclasses.fields(cls):
        if not f.init or f.metadata.get("cli") is False:
            continue
        tp, _ = _base_type(hints[f.name])
        flag = "--" + (prefix + f.name).replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else None
        help_text = docs.get(f.name, "")
        shown = default if f.default is not dataclasses.MISSING else None
        if shown is not None:
            help_text += f" (default: {shown})"
        kwargs: dict[str, Any] = {"dest": prefix + f.name, "help": help_text,
                                  "default": default if defaults else None}
        if tp is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(tp) is tuple:
            kwargs["type"] = _CLI_TYPES[tuple]
            kwargs["metavar"] = "X,Y,..."
        elif typing.get_origin(tp) is typing.Literal:
            choices = typing.get_args(tp)
            kwargs["choices"] = choices
            kwargs["type"] = type(choices[0])
        else:
            kwargs["type"] = _CLI_TYPES.get(tp, tp)
        parser.add_argument(flag, **kwargs)


def cli_overrides(ns: argparse.Namespace, cls: type, *, prefix: str = "") -> dict[str, Any]:
    """The fields of `cls` that were given on the command line."""
    out = {}
    for f in dataclasses.fields(cls):
        value = getattr(ns, prefix + f.name, None)
        if value is not None:
            out[f.name] = value
    return out


def _check_value(cls: type, name: str, tp: Any, value: Any, where: str) -> Any:
    tp, optional = _base_type(tp)
    label = f"{where}{name}"
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{label}: a value is required")
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{label}: {value!r} is not one of {list(allowed)}")
        return value
    if origin is tuple:
        if isinstance(value, str):
            try:
                value = _parse_tuple_of_float(value)
            except ValueError:
                raise ConfigError(f"{label}: expected a list of numbers, got {value!r}") from None
        if not isinstance(value, list | tuple) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        ):
            raise ConfigError(f"{label}: expected a list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{label}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{label}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{label}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{label}: expected a string, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{label}: expected a table, got {value!r}")
        return from_mapping(tp, value, where=f"{label}.")
    return value


def from_mapping(
    cls: type[T], data: dict[str, Any], *, where: str = "", base: T | None = None
) -> T:
    """Build `cls` from a mapping (e.g. a TOML table) over `base` (or the defaults).

    Unknown keys and wrongly typed values raise ConfigError naming `where` + key.
    """
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{where}{unknown[0]}: unknown key (allowed: {', '.join(sorted(names))})"
        )
    hints = _resolved_types(cls)
    values = {k: _check_value(cls, k, hints[k], v, where) for k, v in data.items()}
    if base is None:
        obj = cls(**values)
    else:
        obj = dataclasses.replace(base, **values)  # type: ignore[type-var]
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj
