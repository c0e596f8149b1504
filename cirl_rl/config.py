"""YAML configs with ``key.sub=value`` command-line overrides (in the manner of TorchRL's sota-implementations).

A recipe has a default config ``recipes/configs/<name>.yaml``; that file is also the schema.
A named variant (``config=sgda_cirl_table_b1``) may start with ``base: <name>`` and then only
change keys that the base has. Overrides are parsed as YAML values::

    python recipes/sgda_cirl.py world=envs/lab_maze.json runs=10 optim.eta_q=0.05

An unknown key, or a value of the wrong type, is rejected with a message that names it and
lists what is valid.
"""

from __future__ import annotations

import copy
import difflib
from pathlib import Path
from typing import Any

import yaml

__all__ = ["CONFIG_DIR", "Config", "ConfigError", "apply_overrides", "load_config"]

CONFIG_DIR = Path(__file__).resolve().parent.parent / "recipes" / "configs"


class ConfigError(ValueError):
    """A bad config key or value; the message names it and the fix."""


class Config(dict):
    """A nested dict with attribute access (``cfg.optim.eta_q``)."""

    def __getattr__(self, k):
        try:
            return self[k]
        except KeyError:
            raise AttributeError(k) from None

    def __setattr__(self, k, v):
        self[k] = v

    def to_dict(self) -> dict:
        return _plain(self)

    @staticmethod
    def wrap(d: dict) -> Config:
        return Config({k: Config.wrap(v) if isinstance(v, dict) else v for k, v in d.items()})


def _plain(d):
    return {k: _plain(v) if isinstance(v, dict) else v for k, v in d.items()}


def _resolve(name_or_path: str | Path, config_dir: Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.exists():
        return p
    cand = config_dir / f"{name_or_path}.yaml"
    if cand.exists():
        return cand
    names = sorted(f.stem for f in config_dir.glob("*.yaml"))
    raise ConfigError(f"config '{name_or_path}': no such file {p} or {cand}; named configs are {names}")


def _read(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: invalid YAML ({e})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config keys at top level")
    return data


def _check_types(where: str, key: str, new: Any, old: Any) -> Any:
    if old is None or new is None:
        return new
    if isinstance(old, bool):
        if not isinstance(new, bool):
            raise ConfigError(f"{where}: key '{key}' expects true/false, got {new!r}")
        return new
    if isinstance(old, (int, float)) and not isinstance(old, bool):
        if isinstance(new, str):
            # YAML 1.1 reads 1e-3 (no dot) as a string; take it as the number it means
            try:
                f = float(new)
            except ValueError:
                f = None
            if f is not None and isinstance(old, int) and f.is_integer():
                new = int(f)  # max_iter=2e5
            elif f is not None:
                new = f
        if isinstance(new, bool) or not isinstance(new, (int, float)):
            raise ConfigError(f"{where}: key '{key}' expects a number, got {new!r}")
        return int(new) if isinstance(old, int) and isinstance(new, int) else (float(new) if isinstance(old, float) else new)
    if isinstance(old, str) and not isinstance(new, str):
        raise ConfigError(f"{where}: key '{key}' expects a string, got {new!r}")
    if isinstance(old, dict) and not isinstance(new, dict):
        raise ConfigError(f"{where}: key '{key}' is a section ({sorted(old)}); set one of its keys, e.g. {key}.{next(iter(old), 'x')}=...")
    return new


def _set(cfg: dict, dotted: str, value: Any, where: str) -> None:
    parts = dotted.split(".")
    node = cfg
    for i, p in enumerate(parts):
        prefix = ".".join(parts[: i + 1])
        if not isinstance(node, dict) or p not in node:
            valid = sorted(node) if isinstance(node, dict) else []
            close = difflib.get_close_matches(p, valid, n=1)
            hint = f"; did you mean '{'.'.join(parts[:i] + [close[0]])}'?" if close else ""
            raise ConfigError(f"{where}: unknown config key '{prefix}'{hint} Valid keys here: {valid}")
        if i == len(parts) - 1:
            if isinstance(node[p], dict) and isinstance(value, dict):
                for k, v in value.items():
                    _set(cfg, f"{prefix}.{k}", v, where)
            else:
                node[p] = _check_types(where, prefix, value, node[p])
        else:
            node = node[p]


def _merge(base: dict, over: dict, where: str, prefix: str = "") -> None:
    for k, v in over.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v, where, key + ".")
        else:
            if k not in base:
                close = difflib.get_close_matches(k, list(base), n=1)
                hint = f"; did you mean '{prefix}{close[0]}'?" if close else ""
                raise ConfigError(f"{where}: unknown config key '{key}'{hint} Valid keys here: {sorted(base)}")
            base[k] = _check_types(where, key, v, base[k])


def apply_overrides(cfg: dict, overrides: list[str]) -> dict:
    """Apply ``key.sub=value`` strings (values parsed as YAML) to a copy of ``cfg``."""
    cfg = copy.deepcopy(cfg)
    for ov in overrides:
        if "=" not in ov:
            raise ConfigError(f"override '{ov}': expected key=value, e.g. runs=10 or optim.eta_q=0.05")
        k, v = ov.split("=", 1)
        try:
            val = yaml.safe_load(v) if v != "" else None
        except yaml.YAMLError:
            val = v
        _set(cfg, k.strip(), val, f"override '{ov}'")
    return cfg


def _load_file(path: Path, config_dir: Path, depth: int = 0, default_base: str | None = None) -> dict:
    """Read a config file, resolving ``base: <name>`` chains (the base is the schema). A file without
    ``base`` is merged onto ``default_base`` (the recipe's default config), so its keys are checked too."""
    if depth > 10:
        raise ConfigError(f"{path}: 'base' chain is too deep (a cycle?)")
    data = _read(path)
    base_name = data.pop("base", None)
    if base_name is None and default_base is not None \
            and _resolve(default_base, config_dir).resolve() != Path(path).resolve():
        base_name = default_base
    if base_name is None:
        return data
    cfg = _load_file(_resolve(base_name, config_dir), config_dir, depth + 1)
    _merge(cfg, data, str(path))
    return cfg


def load_config(name: str, overrides: list[str] | None = None, config_dir: Path | None = None) -> Config:
    """The recipe's default config ``name``, or the variant named by a ``config=...`` override, then overrides."""
    config_dir = Path(config_dir or CONFIG_DIR)
    variant, rest = None, []
    for ov in overrides or []:
        if ov.startswith("config="):
            if variant is not None:
                raise ConfigError(f"override '{ov}': config= is already '{variant}'; name one config (a variant "
                                  f"can build on another with 'base: <name>' in its file)")
            variant = ov.split("=", 1)[1]
        else:
            rest.append(ov)
    cfg = _load_file(_resolve(variant or name, config_dir), config_dir, default_base=name if variant else None)
    cfg = apply_overrides(cfg, rest)
    return Config.wrap(cfg)
