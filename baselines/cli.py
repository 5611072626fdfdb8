"""Command-line flags generated from settings dataclasses.

A field declared with :func:`setting` carries its help text (and, where the
flag differs from ``--field-name``, the flag) in its metadata;
:func:`add_flags` turns every such field of a dataclass into an ``argparse``
flag and :func:`flag_values` reads the parsed values back as keyword arguments
of the dataclass.  A new setting with a flag is therefore one line::

    gae_lambda: float = setting(0.95, "GAE lambda")

Types come from the annotation: ``int``, ``float``, ``str`` (and ``Any``),
``X | None`` (default ``None``), ``tuple[int, ...]`` (comma-separated) and
``bool`` (a switch that flips the default: ``--no-...`` for a default of True).
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from typing import Any

_MISSING: Any = dataclasses.MISSING


def setting(default: Any = _MISSING, help: str | None = None, *, flag: str | None = None,
            choices: tuple[Any, ...] | None = None, metavar: str | None = None, scale: float | None = None,
            default_factory: Any = _MISSING) -> Any:
    """A dataclass field; with ``help`` it gets a command-line flag (``flag``, default ``--name-with-dashes``).

    ``scale`` multiplies the flag's value into the setting's unit (e.g. minutes -> seconds: 60).
    """
    meta = {"help": help, "flag": flag, "choices": choices, "metavar": metavar, "scale": scale}
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _int_tuple(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be comma-separated integers, got {text!r}") from None


def _converter(hint: Any) -> Any:
    """argparse ``type`` for an annotation (``bool`` for a switch)."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return _converter(args[0])
    if typing.get_origin(hint) is tuple:
        return _int_tuple
    if hint in (int, float, bool):
        return hint
    return str


def flag_fields(cls: type) -> list[tuple[dataclasses.Field, str, Any]]:
    """``(field, flag, converter)`` of every field of ``cls`` declared with a help text."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.metadata.get("help"):
            out.append((f, f.metadata["flag"] or "--" + f.name.replace("_", "-"), _converter(hints[f.name])))
    return out


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default is _MISSING else f.default


def add_flags(parser: argparse.ArgumentParser | argparse._ArgumentGroup, cls: type, prefix: str) -> None:
    """One flag per :func:`setting` field of ``cls``; parsed values land in ``args.<prefix>.<field>``."""
    for f, flag, conv in flag_fields(cls):
        default, meta = _default(f), f.metadata
        dest = f"{prefix}.{f.name}"
        if conv is bool:
            parser.add_argument(flag, dest=dest, action="store_false" if default else "store_true", help=meta["help"])
            continue
        if meta["scale"] and default is not None:
            default = default / meta["scale"]
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
        text = meta["help"] if default is None or "default" in meta["help"] else f"{meta['help']} (default: {shown})"
        metavar = meta["metavar"] or (None if meta["choices"] else f.name.upper())
        parser.add_argument(flag, dest=dest, type=conv, default=default, choices=meta["choices"], metavar=metavar,
                            help=text)


def flag_values(args: argparse.Namespace, cls: type, prefix: str) -> dict[str, Any]:
    """The keyword arguments of ``cls`` that :func:`add_flags` parsed (scaled into the setting's unit)."""
    out = {}
    for f, _, _ in flag_fields(cls):
        value = getattr(args, f"{prefix}.{f.name}")
        if f.metadata["scale"] and value is not None:
            value = value * f.metadata["scale"]
        out[f.name] = value
    return out


def changed_flags(args: argparse.Namespace, cls: type, prefix: str) -> list[str]:
    """The flags of ``cls`` given a value other than their default."""
    defaults = {f.name: _default(f) for f in dataclasses.fields(cls)}
    return [flag for f, flag, _ in flag_fields(cls)
            if flag_values(args, cls, prefix)[f.name] != defaults[f.name]]
