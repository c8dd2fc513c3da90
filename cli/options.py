"""Options read from the configs: a typer option whose default is a config field's default
and whose help is that field's docstring (one place for both)."""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap
from typing import Any

import typer


MAX_POINTS = 65_536
"""The largest ``--points``: the points sampled per object segment (the agent is trained at
128, ICP samples 1,024; more than a 640x480 mask holds is memory, not accuracy)."""

MODEL_UNITS = ("mm", "cm", "in", "m")
"""The values of ``--model-units``."""


def one_of(values: tuple[str, ...]):
    """An option callback that takes only ``values``: anything else is a usage error (exit 2)
    while the options are parsed, before any work, naming the values."""

    def check(value):
        if value is not None and value not in values:
            raise typer.BadParameter(f"{value!r} is not one of {', '.join(values)}")
        return value

    return check


@functools.lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string literal under each field), by
    field name, whitespace collapsed."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _resolve(config: Any, path: str) -> tuple[Any, str]:
    """(the object holding the field, its name) for a dotted ``path`` into ``config``."""
    *parents, name = path.split(".")
    obj = config
    for p in parents:
        obj = getattr(obj, p)
    if name not in {f.name for f in dataclasses.fields(obj)}:
        raise AttributeError(f"{type(obj).__name__} has no field {name!r}")
    return obj, name


def config_default(config: Any, path: str) -> Any:
    """The value of ``path`` (e.g. ``agent.fusion``) in the config instance ``config``."""
    obj, name = _resolve(config, path)
    return getattr(obj, name)


def config_help(config: Any, path: str) -> str:
    """The docstring of the field at ``path`` (double backticks dropped), for ``--help``."""
    obj, name = _resolve(config, path)
    return field_docs(type(obj))[name].replace("``", "")


def config_option(config: Any, path: str, *flags: str, help: str | None = None, default: Any = ...,
                  **kwargs) -> Any:
    """A typer option for the field at ``path`` of ``config`` (a default instance): its
    default (``default`` overrides it where the option's type differs, e.g. a tuple given as
    "32,64,128"), and its docstring as help (``help`` is appended to it)."""
    value = config_default(config, path) if default is ... else default
    text = config_help(config, path)
    return typer.Option(value, *flags, help=f"{text} {help}" if help else text, **kwargs)

