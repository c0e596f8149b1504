"""The learner registry: the config's ``algorithm`` names a learner, and the learner's builder returns its
:class:`~cirl_rl.core.parts.Parts`, which :class:`~cirl_rl.core.trainer.CIRLTrainer` iterates over.

The registry is open to code outside the package (``docs/extending.md``, "A learner of your own"):

* a module calls :func:`register_learner` (and registers its critics, losses or steps the same way), and
* the config names that module in ``plugins:`` (a module name or a ``.py`` path), or the module's distribution
  declares it in the ``cirl_rl.plugins`` entry-point group; :func:`load_plugins` imports both before the config is
  checked.

Built-in learners are registered at the bottom of this module by ``"module:function"`` strings, imported on first
use (a recipe's ``--check`` stays free of torch). No code outside this module compares ``algorithm`` with a name:
it asks the learner (its ``family``, ``recipe``, ``memory`` estimate, ``thesis`` targets), and a checkpoint says
what it holds (``learner.policy``).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ..core.config import Config, ConfigError
from ..core.metric_names import CONTINUOUS_METRICS, TABULAR_METRICS

__all__ = ["LEARNERS", "Learner", "build_parts", "check_config", "learner", "load_plugins", "make_trainer",
           "register_learner"]

ENTRY_POINT_GROUP = "cirl_rl.plugins"


def _resolve(ref):
    """A callable, or a ``"module:attr"`` string imported now."""
    if not isinstance(ref, str):
        return ref
    mod, _, attr = ref.partition(":")
    return getattr(importlib.import_module(mod), attr)


@dataclass
class Learner:
    """A registered learner.

    Attributes:
        name: the config's ``algorithm``.
        build: ``(cfg, cmdp, demos) -> Parts`` (or ``"module:function"``).
        check: ``(cfg, gamma | None) -> None``: every config error that needs no data (or ``"module:function"``).
        display: the name in summaries and logs (``"SGDA-CIRL"``).
        family: ``"tabular"`` (demonstrations of cells, ``recipes/sgda_cirl.py``) or ``"continuous"`` (of poses,
            ``recipes/sac_cirl.py``): the recipe family and the demonstration kind it takes.
        recipe: the recipe that trains it. config: its named config (``recipes/configs/<config>.yaml``) or a path.
        memory: ``(cfg, world) -> {term: bytes}``, the memory estimate ``--check`` refuses a run by.
        thesis: the key of its Table 4.2 targets in :data:`cirl_rl.app.experiment.THESIS_FINAL`, or ``None``.
        smoke: overrides that make its config a few-second run (the contract test, ``tests/test_learners.py``).
        metrics: the names its evaluation records (``hooks.early_stop_metric`` is checked against them).
    """

    name: str
    build: Callable | str
    check: Callable | str | None = None
    display: str = ""
    family: str = "tabular"
    recipe: str = "recipes/sgda_cirl.py"
    config: str = "sgda_cirl"
    memory: Callable | str = "cirl_rl.model.cost:estimate_memory"
    thesis: str | None = None
    smoke: list[str] = field(default_factory=list)
    metrics: tuple[str, ...] = TABULAR_METRICS

    def build_parts(self, cfg: Config, cmdp, demos):
        self.check_hooks(cfg)
        parts = _resolve(self.build)(cfg, cmdp, demos)
        parts.learner, parts.name = self.name, self.display or self.name
        return parts

    def check_config(self, cfg: Config, gamma: float | None = None) -> None:
        self.check_hooks(cfg)
        if self.check is not None:
            _resolve(self.check)(cfg, gamma)

    def check_hooks(self, cfg: Config) -> None:
        """An early-stop metric this learner's evaluation records."""
        h = cfg.hooks
        if h.early_stop and h.early_stop_metric not in self.metrics:
            raise ConfigError(f"config key 'hooks.early_stop_metric': {self.display} does not record "
                              f"{h.early_stop_metric!r}; choose one of {sorted(self.metrics)}")

    def estimate_memory(self, cfg: Config, world) -> dict[str, float]:
        return _resolve(self.memory)(cfg, world)


LEARNERS: dict[str, Learner] = {}


def register_learner(name: str, build: Callable | str, *, check: Callable | str | None = None, display: str = "",
                     family: str = "tabular", recipe: str | None = None, config: str | None = None,
                     memory: Callable | str | None = None, thesis: str | None = None,
                     smoke: list[str] | None = None, metrics: tuple[str, ...] | None = None,
                     replace: bool = False) -> Learner:
    """Register a learner under ``name`` (the config's ``algorithm``); returns its entry.

    ``family`` is ``"tabular"`` or ``"continuous"``; the config check, recipe, config and memory estimate default to
    the family's. A second registration of a name raises unless ``replace=True``.
    """
    if family not in ("tabular", "continuous"):
        raise ValueError(f"register_learner({name!r}): family {family!r}; choose 'tabular' or 'continuous'")
    if name in LEARNERS and not replace:
        raise ValueError(f"register_learner({name!r}): a learner of that name is registered; pass replace=True")
    tab = family == "tabular"
    check = check if check is not None else (_tabular_check if tab else _sac_check)
    entry = Learner(name, build, check, display or name, family,
                    recipe or ("recipes/sgda_cirl.py" if tab else "recipes/sac_cirl.py"),
                    config or ("sgda_cirl" if tab else "sac_cirl"),
                    memory or ("cirl_rl.model.cost:estimate_memory" if tab else "cirl_rl.model.cost:estimate_memory_sac"),
                    thesis, list(smoke or []), tuple(metrics or (TABULAR_METRICS if tab else CONTINUOUS_METRICS)))
    LEARNERS[name] = entry
    return entry


_LOADED: set[str] = set()


def load_plugins(plugins=(), where: str = "config key 'plugins'") -> None:
    """Import the ``cirl_rl.plugins`` entry points (once) and each of ``plugins``: a module name, or the path of a
    ``.py`` file (relative to the working directory). A plugin registers learners and pieces when imported."""
    if "<entry points>" not in _LOADED:
        _LOADED.add("<entry points>")
        from importlib.metadata import entry_points

        for ep in entry_points(group=ENTRY_POINT_GROUP):
            ep.load()
    for ref in plugins or ():
        ref = str(ref)
        if ref in _LOADED:
            continue
        if ref.endswith(".py"):
            path = Path(ref).expanduser().resolve()
            if not path.is_file():
                raise ConfigError(f"{where}: no such file {ref}; give a module name or the path of a .py file")
            spec = importlib.util.spec_from_file_location(f"cirl_rl_plugin_{path.stem}", path)
            mod = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = mod
            spec.loader.exec_module(mod)
        else:
            try:
                importlib.import_module(ref)
            except ModuleNotFoundError as e:
                if e.name and ref.startswith(e.name):
                    raise ConfigError(f"{where}: no module named {ref!r}; give an importable module or the path of a "
                                      f".py file") from None
                raise
        _LOADED.add(ref)


def learner(name: str, key: str = "algorithm") -> Learner:
    """The learner registered as ``name``; a :class:`ConfigError` naming ``key`` and the choices otherwise."""
    if name not in LEARNERS:
        load_plugins()
    if name not in LEARNERS:
        import difflib

        close = difflib.get_close_matches(str(name), list(LEARNERS), n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ConfigError(f"config key '{key}': unknown learner {name!r}; {hint}choose one of {sorted(LEARNERS)} (a "
                          f"learner of your own: register it in a module and name that module in 'plugins', "
                          f"docs/extending.md)")
    return LEARNERS[name]


def learner_of(cfg: Config) -> Learner:
    """The config's learner, after importing the plugins it names."""
    load_plugins(cfg.get("plugins") or ())
    return learner(cfg.algorithm)


def check_config(cfg: Config, gamma: float | None = None) -> None:
    """Every config error of the config's learner that needs no data (with the world's ``gamma``, also the
    steps whose valid range depends on it), and an early-stop metric the learner's evaluation records."""
    learner_of(cfg).check_config(cfg, gamma)


def build_parts(cfg: Config, cmdp, demos):
    """The config's learner's :class:`~cirl_rl.core.parts.Parts` for ``cmdp`` and its demonstrations."""
    return learner_of(cfg).build_parts(cfg, cmdp, demos)


def make_trainer(cfg: Config, cmdp, expert, demos, output_dir, hooks: list | None = None):
    """Build the config's learner and the trainer that iterates over it (what every recipe calls)."""
    from ..core.trainer import CIRLTrainer

    return CIRLTrainer(cfg, build_parts(cfg, cmdp, demos), cmdp, expert, output_dir, hooks=hooks)


def _tabular_check(cfg: Config, gamma: float | None = None) -> None:
    from ..tabular.build import check_config as check

    check(cfg, gamma)


def _sac_check(cfg: Config, gamma: float | None = None) -> None:
    from ..continuous.build import check_sac_config

    check_sac_config(cfg)


# ----------------------------------------------------------------------------- the built-in learners
_TABULAR = "cirl_rl.tabular.build:build"
register_learner("gda", _TABULAR, display="GDA-CIRL", recipe="recipes/gda_cirl.py",
                 config="gda_cirl", thesis="gda", smoke=["max_iter=30", "hooks.eval_every=10"])
register_learner("sgda", _TABULAR, display="SGDA-CIRL", config="sgda_cirl", thesis="sgda",
                 smoke=["max_iter=30", "hooks.eval_every=10"])
register_learner("q", _TABULAR, display="Q-CIRL", recipe="recipes/q_cirl.py", config="q_cirl",
                 thesis="q", smoke=["max_iter=30", "hooks.eval_every=10"])
register_learner("sac", "cirl_rl.continuous.build:build_sac", display="SAC-CIRL",
                 family="continuous", smoke=[
                     "max_iter=30", "hooks.eval_every=10", "sac.hidden=16", "sac.batch_size=32", "sac.frames_per_batch=4",
                     "sac.init_random_frames=20", "env.num_envs=2", "env.max_steps=30", "env.eval_episodes=2",
                     "env.final_eval_episodes=4", "expert.n_trajectories=4"])
