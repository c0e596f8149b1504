"""The recipes' entry: the one error boundary (bad input exits 2 with one line), the first line, and the
input checks every training recipe makes before any heavy import (config, world, files, output folder)."""

from __future__ import annotations

import datetime as _dt
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..core.config import Config, ConfigError, load_config
from ..core.io import InputError, check_output_dir, read_bytes
from ..model.world import World, WorldError, load_world
from .resume import check_resume_file

if TYPE_CHECKING:

    pass


def user_errors() -> tuple[type[BaseException], ...]:
    """Errors that bad input causes, which a recipe reports as one line with exit status 2, no traceback.

    Every input error of the package is a ``ValueError`` naming the file or key, the field and the fix
    (:class:`~cirl_rl.core.io.InputError`, ``ConfigError``, ``WorldError``, ``CMDPError``,
    ``DemoWorldMismatchError``, ``ProjectionError``, ``ConstraintInfeasibleError``); ``UnicodeDecodeError``
    is one too. ``OSError`` (a path that cannot be read or written) and ``MemoryError`` are input
    problems at a recipe's level as well. Set ``CIRL_RL_DEBUG=1`` to get the traceback instead.
    """
    return (ValueError, OSError, MemoryError)



def _one_line(e: BaseException) -> str:
    """The message of ``e`` as one line, for ``error: ...``."""
    if isinstance(e, MemoryError) or "can't allocate memory" in str(e) or "out of memory" in str(e).lower():
        return ("out of memory: the world or the config asks for more than this machine holds; shrink the world "
                "(field 'dimensions', or a larger 'gridsize'), or lower runs, expert.n_trajectories, "
                "collector.batch_size")
    if isinstance(e, OSError) and not isinstance(e, InputError):
        if e.filename is None and e.strerror is None:      # OSError(msg), ConnectionError(msg): its own words
            msg = " ".join(str(e).split())
            return f"{type(e).__name__}: {msg}" if msg else type(e).__name__
        where = e.filename or "a file"
        return f"{where}: {e.strerror or type(e).__name__}; check the path and its permissions"
    msg = " ".join(str(e).split())
    return msg or type(e).__name__



def _flag(argv: list[str], name: str, env: str) -> tuple[list[str], bool]:
    """``argv`` without ``--<name>`` (or ``<name>=true``), and whether it was there (or the variable ``env`` is 1)."""
    flags = {f"--{name}", f"{name}=true", f"{name}=1"}
    rest = [a for a in argv if a not in flags]
    return rest, len(rest) != len(argv) or os.environ.get(env) == "1"



def run_cli(main, argv, check=None) -> None:
    """The one error boundary of every entry point: run ``check(argv)`` then ``main(argv)``.

    * Bad input (:func:`user_errors`: every input error of the package names the file or key) exits with
      status 2 and one line ``error: ...`` on stderr.
    * Anything else is a bug of cirl-rl, not of the input: one line ``error: internal error ...`` naming the
      exception, with a pointer to ``--debug``, and exit status 1. No traceback either way.
    * ``--debug`` (anywhere in ``argv``; or ``CIRL_RL_DEBUG=1``) lets the exception through, traceback and all.
    * ``--check`` (or ``CIRL_RL_CHECK=1``) runs ``check`` alone: the inputs are read and checked, nothing runs and
      nothing is written; exit 0 and ``inputs ok`` when they pass.

    ``check(argv)``, if given, runs first: the recipe's light checks of its config, its world and the files
    they name (:func:`check_training_inputs`), before main imports torch and starts the work, so a bad input
    answers in a fraction of a second and nothing is written. A ``main`` that returns an ``int`` exits with it.
    """
    argv, debug = _flag(list(argv), "debug", "CIRL_RL_DEBUG")
    argv, check_only = _flag(argv, "check", "CIRL_RL_CHECK")
    before = os.environ.get("CIRL_RL_CHECK")
    try:
        if check_only:           # the checks may go deeper (the pieces' options need torch): nothing runs after
            os.environ["CIRL_RL_CHECK"] = "1"
        if check is not None:
            check(argv)
        if check_only:
            if check is None:
                raise ConfigError("--check: this entry point has no separate input check; run it without --check")
            print("inputs ok")
            return
        code = main(argv)
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # noqa: BLE001 - the boundary: every exception ends in one line
        if debug:
            raise
        memory = isinstance(e, RuntimeError) and ("can't allocate memory" in str(e) or "out of memory" in str(e))
        if isinstance(e, user_errors()) or memory:
            print(f"error: {_one_line(e)}", file=sys.stderr)
            raise SystemExit(2) from None
        msg = " ".join(str(e).split())[:300]
        print(f"error: internal error, a bug in cirl-rl rather than in the input: {type(e).__name__}"
              f"{': ' + msg if msg else ''}; rerun with --debug for the traceback, and please report it",
              file=sys.stderr)
        raise SystemExit(1) from None
    finally:
        if before is None:
            os.environ.pop("CIRL_RL_CHECK", None)
        else:
            os.environ["CIRL_RL_CHECK"] = before
    if isinstance(code, int) and not isinstance(code, bool) and code:
        raise SystemExit(code)



def announce(cfg: Config) -> None:
    """The run's first line, before the heavy imports and the set-up (torch, the LP check, the expert, the
    demonstrations take seconds on a cold cache): what runs, on what, for how long at most."""
    print(f"{cfg.get('config_name') or 'run'}: {int(cfg.runs)} runs, at most {int(cfg.max_iter)} iterations, world "
          f"{cfg.world}; setting up ...", flush=True)



def _get(cfg: dict, dotted: str) -> Any:
    node: Any = cfg
    for p in dotted.split("."):
        if not isinstance(node, dict) or p not in node:
            return None
        node = node[p]
    return node



def input_file(cfg: dict, key: str, what: str) -> Path | None:
    """The file named by config ``key`` (``None`` if unset), checked to be a readable, non-empty regular file;
    else an :class:`~cirl_rl.core.io.InputError` naming the key."""
    value = _get(cfg, key)
    if value is None or value == "":
        return None
    if not isinstance(value, (str, Path)):
        raise InputError(f"config key '{key}': expected a path to a {what}, got {value!r}")
    path = Path(value).expanduser()
    try:
        if key == "expert.demos" and (path / "metadata.yaml").is_file():  # a ROS 2 bag is a folder (bag_demos)
            return path
        if not path.is_file():
            read_bytes(path, what)  # raises the reason: missing, a directory, not a regular file, unreadable
        if path.stat().st_size == 0:
            raise InputError(f"{path}: is empty (0 bytes), not a {what}; it was not written completely, "
                             f"regenerate it")
    except OSError as e:
        raise InputError(f"config key '{key}': {path}: cannot be read ({e.strerror}); check the path") from None
    except InputError as e:
        raise InputError(f"config key '{key}': {e}") from None
    return path



def world_of(cfg: dict, key: str = "world") -> World:
    """``load_world`` of the config's ``world``; a file that is missing or unreadable names the key too."""
    value = _get(cfg, key)
    if not isinstance(value, (str, Path)) or value == "":
        raise ConfigError(f"config key '{key}': expected a path to a world JSON file (e.g. envs/gridworld_6x6.json), "
                          f"got {value!r}")
    try:
        return load_world(value)
    except WorldError as e:
        if "field '" in str(e):
            raise
        raise WorldError(f"config key '{key}': {e}") from None



def check_training_inputs(argv: list[str], default_config: str = "sgda_cirl") -> tuple[Config, World]:
    """What a training recipe checks before the heavy imports: the config (keys, types, ranges), the world
    (fields and size), the files named by ``expert.demos`` and ``resume``, and ``output.dir``.

    Cheap (no torch, a few milliseconds), and the same checks main makes, so an input error answers
    before any work starts and before anything is written. Raises the error main would raise.
    """
    from ..model.cost import check_cost
    from .registry import learner_of

    cfg = load_config(default_config, argv)
    base = load_config(default_config, [])
    lrn, recipe_lrn = learner_of(cfg), learner_of(base)
    if lrn.family != recipe_lrn.family:                          # the learner family the recipe runs
        name = next((a.split("=", 1)[1] for a in argv if a.startswith("config=")), cfg.get("config_name"))
        raise ConfigError(f"config '{name}' trains algorithm {cfg.algorithm!r}, which this recipe does not (it runs "
                          f"{base.algorithm!r}); run it with {lrn.recipe}")
    world = world_of(cfg)
    check_cost(cfg, world, lrn.estimate_memory)  # memory the sizes imply, before anything is allocated
    input_file(cfg, "expert.demos", "demonstrations file")
    input_file(cfg, "resume", "training checkpoint")
    output_dir_for(cfg)
    if os.environ.get("CIRL_RL_CHECK") == "1":  # --check: the pieces' options and the files' contents too
        from .registry import check_config

        check_config(cfg, world.gamma)
        demos = input_file(cfg, "expert.demos", "demonstrations file")
        if demos is not None and lrn.family == "tabular":
            from ..model.demos import load_demonstrations
            try:
                load_demonstrations(demos, world)
            except InputError as e:
                raise type(e)(f"config key 'expert.demos': {e}") from None
        if cfg.get("resume"):
            check_resume_file(cfg.resume, world, cfg)
    return cfg, world



#: outputs of a finished or running training run: a folder holding one is not written over
_RUN_OUTPUTS = ("checkpoint.pt", "summary.json")



def output_dir_for(cfg: Config) -> Path:
    """The run's output folder: ``output.dir``, or ``outputs/<config_name>/<timestamp>`` (a new one).

    Checked, not created: ``output.dir`` must not be a file (nor lie under one), and a folder that holds
    another run's outputs (``checkpoint.pt``, ``summary.json``) is refused, so they are never lost, unless
    this run resumes from that folder's checkpoint. Raises :class:`~cirl_rl.core.io.InputError` naming ``output.dir``.
    """
    out_cfg = cfg.get("output") or {}
    if out_cfg.get("dir"):
        out = check_output_dir(out_cfg["dir"], "output.dir")
        held = [f for f in _RUN_OUTPUTS if (out / f).exists()]
        resume = cfg.get("resume")
        if held and not (resume and Path(resume).resolve().parent == out.resolve()):
            raise InputError(f"config key 'output.dir': {out} already holds the outputs of a run ({', '.join(held)}), "
                             f"which this run would overwrite; choose a new folder (or leave output.dir unset for a "
                             f"timestamped one), or continue that run with resume={out / 'checkpoint.pt'}")
        return out
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = base = Path("outputs") / str(cfg.get("config_name", "run")) / stamp
    k = 1
    while out.exists():  # two runs started in the same second
        out, k = base.with_name(f"{stamp}-{k}"), k + 1
    return check_output_dir(out, "output.dir")
