"""The arguments of an entry point that has no YAML config (``recipes/robot_rollout.py``, ``python -m
cirl_rl.model.export``), read into its typed schema (:mod:`cirl_rl.core.tool_schema`) the way every recipe reads its own.

Each key is ``key=value`` (values read as YAML: ``start=[7,8]``, ``sample=true``), as in every other recipe. The
older ``--flags`` stay as aliases: ``--start 7 8``, ``--max-steps 5``, ``--sample``, ``--out=runs/x``. A key given
twice, by either spelling, is refused, as is an unknown one (with the near miss). Nothing here imports torch.
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any

import yaml

from .schema import ConfigError, validate

__all__ = ["parse_tool_args"]


def _nargs(meta: dict) -> int:
    return {"bool": 0, "pair": 2}.get(meta.get("kind"), 1)


def _value(raw: str) -> Any:
    try:
        return yaml.safe_load(raw) if raw != "" else None
    except yaml.YAMLError:
        return raw


def parse_tool_args(argv: list[str], schema, *, tool: str, positional: str | None = None) -> dict[str, Any]:
    """``argv`` as a complete, checked mapping of ``schema``'s keys (its defaults for the rest).

    Args:
        argv: ``key=value`` strings and ``--flag value...`` aliases (``--key-name`` for ``key_name``).
        schema: a dataclass of :mod:`cirl_rl.core.tool_schema`. tool: the entry point's name, for the messages.
        positional: the key that a bare argument sets (``python -m cirl_rl.export <checkpoint>``).

    Raises:
        ConfigError: naming the argument, the key and what it takes.
    """
    fields = {f.name: dict(f.metadata) for f in dataclasses.fields(schema)}
    flags = {"--" + name.replace("_", "-"): name for name in fields}
    data: dict[str, Any] = {}
    given: dict[str, str] = {}

    def put(key: str, value: Any, arg: str) -> None:
        if key in given:
            raise ConfigError(f"{tool}: argument '{arg}': key '{key}' is given twice (also '{given[key]}'); give it "
                              f"once")
        given[key] = arg
        data[key] = value

    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg.startswith("--"):
            flag, eq, inline = arg.partition("=")
            key = flags.get(flag)
            if key is None:
                close = difflib.get_close_matches(flag, list(flags), n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise ConfigError(f"{tool}: unknown option '{flag}'{hint} Options (also as key=value): "
                                  f"{sorted(fields)}")
            n = _nargs(fields[key])
            if eq:
                put(key, _value(inline), arg)
                i += 1
                continue
            vals = argv[i + 1: i + 1 + n]
            if len(vals) < n or any(v.startswith("--") and not _is_number(v) for v in vals):
                raise ConfigError(f"{tool}: option '{flag}' takes {n} value{'s' if n > 1 else ''} (or write "
                                  f"{key}=...), got {' '.join(vals) or 'none'}")
            put(key, True if n == 0 else (_value(vals[0]) if n == 1 else [_value(v) for v in vals]),
                " ".join([arg, *vals]))
            i += 1 + n
            continue
        if "=" in arg:
            key, raw = arg.split("=", 1)
            key = key.strip()
            if key not in fields:
                close = difflib.get_close_matches(key, list(fields), n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise ConfigError(f"{tool}: unknown config key '{key}'{hint} Keys: {sorted(fields)}")
            put(key, _value(raw), arg)
        elif positional is not None and positional not in given:
            put(positional, arg, arg)
        else:
            raise ConfigError(f"{tool}: argument '{arg}': expected key=value (keys: {sorted(fields)})")
        i += 1
    try:
        return validate(data, schema)
    except ConfigError as e:
        raise ConfigError(f"{tool}: {e}") from None


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True
