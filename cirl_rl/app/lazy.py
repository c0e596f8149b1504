"""Modules imported on first use: torch, tensordict, cvxpy and the trainer take seconds to import; a recipe checks
its config and world (:func:`cirl_rl.app.entry.run_cli`) before any of them loads."""

from __future__ import annotations

__all__ = ["constrained", "exact", "torch"]


class _Lazy:
    """A module imported on first use. torch, tensordict, cvxpy and the trainer take seconds to import;
    a recipe checks its config and world (:func:`run_cli`) before any of them loads."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr):
        import importlib

        return getattr(importlib.import_module(self._name, __package__), attr)


torch = _Lazy("torch")
constrained = _Lazy("..model.constrained")
exact = _Lazy("..model.exact")
