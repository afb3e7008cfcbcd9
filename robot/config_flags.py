"""Command-line flags that override fields of a config dataclass, their defaults read
from it: a default lives in the dataclass only.

    flags = ConfigFlags(parser, TrainConfig())
    flags.add("--envs", "num_envs")
    flags.add("--teacher-minutes", "teacher_config.minutes", help="wall time of DAgger")
    config = flags.build(parser.parse_args())
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

_TYPES = {"int": int, "float": float, "str": str}


def default_of(function: Any, parameter: str) -> Any:
    """The default of ``function``'s keyword ``parameter``: a flag that sets a plain
    function's argument reads its default from the signature, not a copy."""
    import inspect

    value = inspect.signature(function).parameters[parameter].default
    if value is inspect.Parameter.empty:
        raise KeyError(f"{function.__name__}'s {parameter!r} has no default")
    return value


def field_at(config: Any, path: str) -> tuple[Any, dataclasses.Field]:
    """The value and dataclass field at ``path`` (dotted through nested configs); KeyError
    names a field the config lacks."""
    *groups, name = path.split(".")
    for group in groups:
        config = getattr(config, group)
    fields = {f.name: f for f in dataclasses.fields(config)}
    if name not in fields:
        raise KeyError(f"{type(config).__name__} has no field {name!r}")
    return getattr(config, name), fields[name]


def replace_at(config: Any, path: str, value: Any) -> Any:
    """``config`` with the field at ``path`` (dotted) set to ``value``."""
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(config, **{head: value})
    return dataclasses.replace(config, **{head: replace_at(getattr(config, head), rest, value)})


class ConfigFlags:
    def __init__(self, parser: argparse.ArgumentParser, config: Any):
        self.parser, self.config = parser, config
        self._paths: dict[str, str] = {}

    def add(self, flag: str, path: str, help: str | None = None, **kwargs) -> None:
        """``flag`` sets the field at ``path`` (dotted through nested configs); its type and
        default come from the field. A bool field is a switch (``--flag`` / ``--no-flag``)."""
        default, field = field_at(self.config, path)
        kind = str(field.type).replace(" | None", "").replace("Optional[", "").rstrip("]")
        dest = flag.lstrip("-").replace("-", "_")
        shown = f"(default: {default})" if default is not None else ""
        text = f"{help} {shown}".strip() if help else shown or None
        if kind == "bool":
            kwargs.setdefault("action", argparse.BooleanOptionalAction if default else "store_true")
        elif "choices" not in kwargs or kind in _TYPES:
            kwargs.setdefault("type", _TYPES.get(kind, str))
        self.parser.add_argument(flag, dest=dest, default=default, help=text, **kwargs)
        self._paths[dest] = path

    def build(self, args: argparse.Namespace) -> Any:
        """The config with every added flag's value."""
        config = self.config
        for dest, path in self._paths.items():
            config = replace_at(config, path, getattr(args, dest))
        return config
