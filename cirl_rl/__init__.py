"""cirl-rl: constrained inverse reinforcement learning on PyTorch and TorchRL.

The package is laid out in layers (``docs/extending.md``, "Layout and import rules"):

* ``core``: the loop, its contracts, hooks, dual steps, projections, averaging, schedule, schema, config, io;
* ``model``: worlds, the tabular CMDP, exact and constrained solvers, metrics, features, checkpoints, demonstrations;
* ``tabular`` and ``continuous``: the learners' pieces (GDA/SGDA/Q-CIRL; SAC-CIRL);
* ``app``: the learner registry, experiments and sweeps.

The names below are the public entry points, imported on first use (``import cirl_rl`` stays free of torch):
``from cirl_rl import load_world, register_learner, make_trainer``. The old flat module paths (``cirl_rl.world``,
``cirl_rl.trainer``, ...) are shims kept for one release.
"""

from .core.version import __version__

#: public name -> the module that defines it
_PUBLIC = {
    "InputError": "cirl_rl.core.io", "atomic_write": "cirl_rl.core.io", "atomic_write_json": "cirl_rl.core.io",
    "torch_load": "cirl_rl.core.io", "ConfigError": "cirl_rl.core.config", "load_config": "cirl_rl.core.config",
    "World": "cirl_rl.model.world", "load_world": "cirl_rl.model.world", "TabularCMDP": "cirl_rl.model.cmdp",
    "load_checkpoint": "cirl_rl.model.checkpoint", "load_policy": "cirl_rl.model.checkpoint",
    "load_demonstrations": "cirl_rl.model.demos", "register_learner": "cirl_rl.app.registry",
    "load_plugins": "cirl_rl.app.registry", "make_trainer": "cirl_rl.app.registry",
}

__all__ = ["__version__", *_PUBLIC]


def __getattr__(name):
    if name in _PUBLIC:
        import importlib

        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'cirl_rl' has no attribute {name!r}")
