"""``python -m cirl_rl.export``: a learned reward as a plain table (``.npz`` and ``.json``), usable without cirl-rl.

    python -m cirl_rl.export outputs/sgda_cirl/<stamp>/checkpoint.pt            # -> reward.npz, reward.json beside it
    python -m cirl_rl.export outputs/.../checkpoint.pt out=exported/ name=sgda   # (--out, --name: the same)

The command line of :mod:`cirl_rl.model.export`, whose names it re-exports (the table's contents and conventions
are in that module's docstring). A public entry point: it may import any layer.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .core.io import check_output_dir
from .model.checkpoint import load_checkpoint
from .model.export import FORMAT, export_reward, load_reward_table, reward_table

__all__ = ["FORMAT", "export_reward", "load_reward_table", "main", "reward_table"]


def _check(argv: list[str]) -> dict:
    """The arguments, the output folder and the checkpoint's kind, before anything is written (``--check``)."""
    from .core.cli import parse_tool_args
    from .core.schema import ConfigError
    from .core.tool_schema import ExportConfig

    a = parse_tool_args(argv, ExportConfig, tool="python -m cirl_rl.export", positional="checkpoint")
    if a["checkpoint"] is None:
        raise ConfigError("python -m cirl_rl.export: give the checkpoint: python -m cirl_rl.export "
                          "<run>/checkpoint.pt [out=<folder>] [name=reward]")
    if not a["name"].strip() or any(c in a["name"] for c in "/\\") or a["name"] in (".", ".."):
        raise ConfigError(f"python -m cirl_rl.export: config key 'name' is a file stem, not a path; got "
                          f"{a['name']!r}")
    if a["out"] is not None:
        check_output_dir(a["out"], "out")
    load_checkpoint(a["checkpoint"])
    folder = Path(a["out"]) if a["out"] is not None else Path(a["checkpoint"]).parent
    held = [f"{a['name']}{ext}" for ext in (".npz", ".json") if (folder / f"{a['name']}{ext}").exists()]
    if held and not a["overwrite"]:
        raise ConfigError(f"python -m cirl_rl.export: {folder} already holds {', '.join(held)}; give another name= "
                          f"or out=, or add overwrite=true to replace it")
    return a


def _main(argv: list[str]) -> tuple[Path, Path]:
    a = _check(argv)
    npz, js = export_reward(a["checkpoint"], a["out"], a["name"])
    print(f"wrote {npz} and {js}")
    return npz, js


def main(argv: list[str] | None = None) -> tuple[Path, Path] | None:
    """``python -m cirl_rl.export <checkpoint> [out=...] [name=...]`` (``--out``, ``--name`` as aliases), under the
    one error boundary (:func:`cirl_rl.app.experiment.run_cli`): bad input exits 2 with one line."""
    from .app.experiment import run_cli

    result: list = []
    run_cli(lambda a: result.append(_main(a)), list(sys.argv[1:] if argv is None else argv), check=_check)
    return result[0] if result else None


if __name__ == "__main__":
    main()
