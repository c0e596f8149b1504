"""Checking the options a config passes to a piece by name: every builder's way to turn a piece's ``ValueError``
into a :class:`~cirl_rl.core.config.ConfigError` that names the key, and to check ``*_kwargs`` against the
piece's signature ("did you mean") before any data is built.
"""

from __future__ import annotations

import inspect
from contextlib import contextmanager

from .config import ConfigError

__all__ = ["check_dual_options", "check_options", "config_errors"]


@contextmanager
def config_errors(key: str, by_word: dict[str, str] | None = None):
    """Re-raise a ``ValueError`` of a piece the config builds as a :class:`ConfigError` naming ``key``
    (or ``by_word[w]`` when the message mentions ``w``)."""
    try:
        yield
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
        msg = str(e)
        key = next((k for w, k in (by_word or {}).items() if w in msg), key)
        raise ConfigError(msg if msg.startswith(key) or f"'{key}'" in msg else f"config key '{key}': {msg}") from None


def check_options(key: str, cls, kwargs: dict, skip: int = 0) -> None:
    """The options of ``key`` must be keyword arguments of ``cls`` (past its first ``skip`` positionals)."""
    import difflib

    params = dict(list(inspect.signature(cls).parameters.items())[skip:])
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return
    for k in kwargs:
        if k not in params:
            close = difflib.get_close_matches(k, list(params), n=1)
            hint = f"; did you mean '{key}.{close[0]}'?" if close else ""
            raise ConfigError(f"config key '{key}.{k}': {cls.__name__} has no option {k!r}{hint} "
                              f"Options: {sorted(params)}")
        _check_option_type(f"{key}.{k}", params[k], kwargs[k])


def _check_option_type(key: str, param: inspect.Parameter, v) -> None:
    """A piece's option has the type of its constructor's default (or annotation): true/false for a flag, a
    finite number for a float, a whole number for an int, a name for a string. ``None`` where the default is."""
    import math

    ann = param.annotation if isinstance(param.annotation, str) else getattr(param.annotation, "__name__", "")
    d = param.default
    optional = d is None or "None" in ann
    if v is None:
        if optional:
            return
        raise ConfigError(f"config key '{key}' needs a value (null is not allowed here)")
    kind = ("bool" if isinstance(d, bool) or ann.startswith("bool") else
            "int" if (isinstance(d, int) and not isinstance(d, bool)) or ann.startswith("int") else
            "float" if isinstance(d, float) or ann.startswith("float") else
            "str" if isinstance(d, str) or ann.startswith("str") else None)
    if kind == "bool" and not isinstance(v, bool):
        raise ConfigError(f"config key '{key}' expects true/false, got {v!r}")
    if kind in ("int", "float"):
        if isinstance(v, (list, tuple)) and "list" not in ann and "Sequence" not in ann and "Tensor" not in ann:
            raise ConfigError(f"config key '{key}' expects a number, got {v!r}")
        if not isinstance(v, (list, tuple)):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"config key '{key}' expects a number, got {v!r}")
            if not math.isfinite(v):
                raise ConfigError(f"config key '{key}' must be a finite number, got {v!r}")
            if kind == "int" and not float(v).is_integer():
                raise ConfigError(f"config key '{key}' expects a whole number, got {v!r}")
    if kind == "str" and not isinstance(v, str):
        raise ConfigError(f"config key '{key}' expects a name, got {v!r}")


def check_dual_options(cfg) -> None:
    """``dual.reward_kwargs`` and ``dual.constraint_kwargs`` name options their steps take ("did you mean"), with
    values the steps accept: one ConfigError naming the key, before any data is built (every builder calls it)."""
    from .dual import DUAL_CONSTRAINT_STEPS, DUAL_REWARD_STEPS

    d = cfg.dual
    for key, reg, name, kw in (("dual.reward_kwargs", DUAL_REWARD_STEPS, d.reward, d.reward_kwargs),
                               ("dual.constraint_kwargs", DUAL_CONSTRAINT_STEPS, d.constraint, d.constraint_kwargs)):
        if not kw or name not in reg:
            continue
        check_options(key, reg[name], dict(kw), skip=1)
        with config_errors(key):
            reg[name](1.0, **dict(kw))
