"""YAML configs with ``key.sub=value`` command-line overrides (in the manner of TorchRL's sota-implementations).

Every key, its type, range and default is declared once, in :mod:`cirl_rl.core.schema`;
``recipes/configs/sgda_cirl.yaml`` lists them commented out, with what each means (a test keeps the list equal to
the schema), and sets nothing else; every other config states only what it changes (tested). A named
variant (``config=sgda_cirl_table_b1``) starts with ``base: <name>`` and changes a few keys; a
file without ``base`` is read on top of the recipe's default config. Overrides are parsed as
YAML values::

    python recipes/sgda_cirl.py world=envs/lab_maze.json runs=10 optim.eta_q=0.05

An unknown key (with its near miss), a value of the wrong type, a number that is not finite or
out of range, an integer key given a fraction: each is a :class:`ConfigError` naming the key.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from .schema import FREE_MAPPINGS, ConfigError, _check_value, defaults, field_meta, unknown_key, validate

__all__ = ["CONFIG_DIR", "Config", "ConfigError", "apply_overrides", "load_config"]

CONFIG_DIR = Path(__file__).resolve().parents[2] / "recipes" / "configs"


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
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return p
    cand = config_dir / f"{name_or_path}.yaml"
    if cand.is_file():
        return cand
    names = sorted(f.stem for f in config_dir.glob("*.yaml"))
    raise ConfigError(f"config '{name_or_path}': no such file {p} or {cand}; named configs are {names}")


class _UniqueKeyLoader(yaml.SafeLoader):
    """A YAML loader that rejects a key given twice in one mapping (YAML would keep the last)."""


def _no_duplicates(loader, node, deep=False):
    seen = set()
    for k_node, _ in node.value:
        k = loader.construct_object(k_node, deep=deep)
        if k in seen:
            raise yaml.constructor.ConstructorError(None, None, f"key {k!r} is given twice", k_node.start_mark)
        seen.add(k)
    return loader.construct_mapping(node, deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _no_duplicates)


def _read(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file; pass a YAML config") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the config file ({e.strerror or e})") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: invalid YAML ({' '.join(str(e).split())})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config keys at top level")
    return data


def _meta_like(old: Any) -> dict | None:
    """Checks for a key of a config without schema (e.g. ``make_expert``'s): the type of its default."""
    if isinstance(old, dict):
        return None
    if isinstance(old, bool):
        return {"kind": "bool"}
    if isinstance(old, int):
        return {"kind": "int", "none": False}
    if isinstance(old, float):
        return {"kind": "float", "none": False}
    if isinstance(old, str):
        return {"kind": "str", "none": False}
    return {"kind": "any"}


def _set(cfg: dict, dotted: str, value: Any, where: str, schema: bool = True) -> None:
    """Set one dotted key in the full ``cfg``, checking the key and the value (against the training schema,
    or with ``schema=False`` against the type of the key's current value)."""
    parts = dotted.split(".")
    node = cfg
    for i, p in enumerate(parts):
        prefix = ".".join(parts[: i + 1])
        parent = ".".join(parts[:i])
        if parent in FREE_MAPPINGS:  # loss.q_kwargs.alpha=0.5: any option name
            node[".".join(parts[i:])] = value
            return
        if not isinstance(node, dict) or p not in node:
            raise ConfigError(f"{where}: {unknown_key(prefix, node if isinstance(node, dict) else [])}")
        if i == len(parts) - 1:
            meta = field_meta(prefix) if schema else _meta_like(node[p])
            if meta is None:  # a section
                if not isinstance(value, dict):
                    sub = sorted(node[p])
                    raise ConfigError(f"{where}: config key '{prefix}' is a section ({sub}); set one of its keys, "
                                      f"e.g. {prefix}.{sub[0] if sub else 'x'}=...")
                for k, v in value.items():
                    _set(cfg, f"{prefix}.{k}", v, where, schema)
            else:
                try:
                    # a mapping given whole (loss.q_kwargs: {...}) replaces its base's; one option at a time
                    # (loss.q_kwargs.alpha=0.5) adds to it
                    node[p] = value if meta["kind"] == "any" else _check_value(prefix, value, meta)
                except ConfigError as e:
                    raise ConfigError(f"{where}: {e}") from None
        else:
            node = node[p]


def _merge(cfg: dict, over: dict, where: str, prefix: str = "") -> None:
    for k, v in over.items():
        _set(cfg, f"{prefix}{k}", v, where)


def check_no_repeats(overrides) -> None:
    """A key given twice on the command line is refused (as the YAML and JSON readers refuse a duplicate key):
    the ConfigError names both."""
    seen: dict[str, str] = {}
    for ov in overrides:
        if "=" not in ov:
            continue
        k = ov.split("=", 1)[0].strip()
        if k in seen:
            raise ConfigError(f"override '{ov}': key '{k}' is given twice (also '{seen[k]}'); give it once")
        seen[k] = ov


def apply_overrides(cfg: dict, overrides: list[str], schema: bool | None = None) -> dict:
    """Apply ``key.sub=value`` strings (values parsed as YAML) to a copy of ``cfg``, checked against the
    training schema (``schema=True``; default when ``cfg`` has the schema's keys) or the types of ``cfg``'s
    own values (``schema=False``, for a recipe with its own small config)."""
    if schema is None:
        schema = set(cfg) == set(defaults())
    cfg = copy.deepcopy(cfg)
    check_no_repeats(overrides)
    for ov in overrides:
        if "=" not in ov:
            raise ConfigError(f"override '{ov}': expected key=value, e.g. runs=10 or optim.eta_q=0.05")
        k, v = ov.split("=", 1)
        if not k.strip():
            raise ConfigError(f"override '{ov}': no key before '='; write key=value, e.g. runs=10")
        try:
            val = yaml.safe_load(v) if v != "" else None
        except yaml.YAMLError:
            val = v
        _set(cfg, k.strip(), val, f"override '{ov}'", schema)
    return cfg


def _chain(path: Path, config_dir: Path, default_base: str | None, depth: int = 0) -> list[tuple[Path, dict]]:
    """The files of a ``base:`` chain, root first. A file without ``base`` (other than the recipe's
    default) is read on top of ``default_base``, so its keys are checked and the rest are the recipe's.
    The root config, the one named by the schema's default ``config_name`` (``sgda_cirl``), is the schema's
    defaults themselves: it is read on top of nothing, whichever recipe names it."""
    if depth > 10:
        raise ConfigError(f"{path}: 'base' chain is too deep (a cycle?)")
    data = _read(path)
    base_name = data.pop("base", None)
    root = Path(path).resolve() == _resolve(defaults()["config_name"], CONFIG_DIR).resolve()
    if base_name is None and default_base is not None and not root \
            and _resolve(default_base, config_dir).resolve() != Path(path).resolve():
        base_name = default_base
    if base_name is None:
        return [(path, data)]
    if not isinstance(base_name, str) or not base_name.strip():
        raise ConfigError(f"{path}: field 'base' must name a config (e.g. base: sgda_cirl), got {base_name!r}")
    return _chain(_resolve(base_name, config_dir), config_dir, None, depth + 1) + [(path, data)]


def _beside(config_file: Path, ref):
    """A relative ``.py`` plugin path named in a config file, resolved beside that file when it is there."""
    if isinstance(ref, str) and ref.endswith(".py") and not Path(ref).is_absolute():
        cand = Path(config_file).parent / ref
        if cand.is_file():
            return str(cand.resolve())
    return ref


def load_config(name: str, overrides: list[str] | None = None, config_dir: Path | None = None) -> Config:
    """The recipe's default config ``name``, or the variant named by a ``config=...`` override, then
    overrides; complete and checked against :mod:`cirl_rl.core.schema`."""
    config_dir = Path(config_dir or CONFIG_DIR)
    variant, rest = None, []
    for ov in overrides or []:
        if ov.startswith("config="):
            if variant is not None:
                raise ConfigError(f"override '{ov}': config= is already '{variant}'; name one config (a variant "
                                  f"can build on another with 'base: <name>' in its file)")
            variant = ov.split("=", 1)[1]
            if not variant.strip():
                names = sorted(f.stem for f in config_dir.glob("*.yaml"))
                raise ConfigError(f"override '{ov}': config= is empty; name a config ({names}) or a .yaml file, "
                                  f"or leave config= out for the default")
        else:
            rest.append(ov)
    cfg = defaults()
    for path, data in _chain(_resolve(variant or name, config_dir), config_dir, default_base=name if variant else None):
        _merge(cfg, data, str(path))
        if isinstance(data, dict) and isinstance(data.get("plugins"), list):  # a plugin file beside its config
            cfg["plugins"] = [_beside(path, ref) for ref in cfg["plugins"]]
    cfg = apply_overrides(cfg, rest)
    return Config.wrap(validate(cfg))
