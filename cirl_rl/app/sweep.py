"""Hyperparameter sweeps: grid and random search, along the run dimension where a key allows it, as Ray Tune
trials where it does not.

A sweep is a base config, the keys it sweeps and a number of seeds per setting::

    python recipes/sweep.py base=sgda_cirl grid.optim.eta_w=[0.1,0.3,1] grid.optim.eta_pi=[0.2,0.5] seeds=5
    python recipes/sweep.py random.optim.eta_w=[0.01,1] random.optim.eta_q=[0.1,1] samples=20 seeds=3

**Along R.** The per-run keys of the schema (:data:`~cirl_rl.core.schema.PER_RUN_KEYS`: the step sizes, the schedule's
``t0``, ``beta``, the projection radius, the exploration ``eps``) are numbers inside the same tensors: the
``G`` settings of a trial become one config with ``runs = G x seeds`` and a list of ``G`` values per key (each
held by ``seeds`` consecutive runs), trained as one set of tensors in one process. 100 settings then cost about
as much as 100 seeds (``bench/bench_sweep.py``).

**Trials.** Every other key (the world, the collector's layout, the algorithm, ...) changes the shapes or the
pieces, so each of its values is a separate trial: a function trainable on Ray Tune (:func:`tune_trainable`,
``tune.report(metrics, checkpoint=...)``, resumed from ``tune.get_checkpoint()``), local by default
(``ray.init(num_cpus=<this machine's CPUs>)``), or on a cluster with ``ray.address=auto`` / an address.
``asha=true`` stops poor trials early (ASHA on the trial's mean metric). A sweep whose settings all ride along
R is one trial and runs in this process, without Ray.

**Runs' random streams.** The runs of one config share the collector's generator and the demonstrations'
draw: run ``r`` of a batch is not the run ``r`` of a smaller config, but it is the run ``r`` of the same
``runs`` with any other values of the per-run keys (bit for bit, ``tests/test_sweep.py``). Every trial uses the
same ``seed``, so a trial's ``summary.json`` equals that trial's config run alone
(``python recipes/sgda_cirl.py config=<out>/trials/<id>/config.yaml``).

**Outputs** (``out=...``, default ``outputs/sweeps/<base>/<timestamp>``): ``results.csv`` and ``results.md``
(one row per setting, mean ± std over its seeds, best first), ``sweep.png`` (the metric against each swept
key), ``heatmap.png`` (two numeric keys), ``best.yaml`` (the best setting as a config of scalars with
``runs = seeds``: ``python recipes/sgda_cirl.py config=<out>/best.yaml``) and, unless ``confirm=false``, that
config run once more in ``best/`` (its own seeds' row, which ``best.yaml`` reproduces exactly), ``sweep.json``
(the plan) and ``trials/<id>/`` (each trial's config, summary and figures). ``resume=<out>`` continues an
interrupted sweep: finished trials are not run again (Ray's ``Tuner.restore``; a trial whose ``summary.json``
exists is skipped), unfinished ones continue from their last checkpoint.

Modules (every name importable from here): the arguments in :mod:`cirl_rl.app.sweep_spec`, the plan in
:mod:`cirl_rl.app.sweep_plan`, the trials (in this process and on Ray Tune) in :mod:`cirl_rl.app.sweep_trials`,
the tables, figures and ``best.yaml`` in :mod:`cirl_rl.app.sweep_results`; the driver :func:`run_sweep` here.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path

import yaml

from ..core.config import ConfigError
from ..core.schema import PER_RUN_KEYS
from .sweep_plan import (  # noqa: F401  (importable from here as before)
    Trial,
    _along_keys,
    _base_name,
    _log_scale,
    _ov,
    _random_points,
    plan,
    settings,
    trial_config,
)
from .sweep_results import (  # noqa: F401  (importable from here as before)
    _fmt,
    _rows,
    best_config,
    write_figures,
    write_tables,
)
from .sweep_spec import (  # noqa: F401  (importable from here as before)
    _OPTIONS,
    _RANGES,
    METRICS,
    SweepSpec,
    _option_value,
    parse_args,
)
from .sweep_trials import (  # noqa: F401  (importable from here as before)
    _HISTORY,
    _absolute,
    _run_ray,
    train_trial,
    tune_trainable,
)

__all__ = ["METRICS", "SweepSpec", "Trial", "parse_args", "plan", "ray_available", "run_sweep", "tune_trainable"]

INSTALL = 'pip install -e ".[sweep]"  (Ray Tune, pinned in constraints.txt: pip install -c constraints.txt ...)'


def ray_available() -> bool:
    # defined here, beside run_sweep that calls it, so that patching cirl_rl.app.sweep.ray_available reaches it
    try:
        import ray  # noqa: F401
        from ray import tune  # noqa: F401
    except ImportError:
        return False
    return True


# ----------------------------------------------------------------------------- the driver
def run_sweep(spec: SweepSpec) -> dict:
    """Plan, run (in this process, or on Ray Tune), and write the results; returns ``{"out", "rows", "best"}``."""
    root = Path.cwd()
    if spec.resume:
        out = Path(spec.resume)
        saved = out / "sweep.json"
        if not saved.exists():
            raise ConfigError(f"sweep option 'resume': {out} holds no sweep.json; pass the folder of a sweep")
        resumed = SweepSpec(**{**json.loads(saved.read_text())["spec"], "resume": str(out)})
        engine = spec.engine if spec.engine != "auto" else resumed.engine
        spec = resumed
        spec.engine = engine
    else:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        out = Path(spec.out) if spec.out else Path("outputs") / "sweeps" / Path(spec.base).stem / stamp
        if (out / "sweep.json").exists():
            raise ConfigError(f"sweep option 'out': {out} already holds a sweep; continue it with resume={out}, or "
                              f"choose a new folder")
    trials, along, outer = plan(spec)
    keys = outer + along
    n_ray = len(trials)
    engine = spec.engine
    if engine == "auto":
        engine = "serial" if n_ray == 1 and not spec.ray.get("address") else "ray"
    if engine == "ray" and not ray_available():
        raise ConfigError(f"this sweep needs Ray Tune: {n_ray} trials ({', '.join(outer) or 'engine=ray'} cannot ride "
                          f"along the run dimension). Install it: {INSTALL}; or sweep only the per-run keys "
                          f"({', '.join(PER_RUN_KEYS)}), which run in one process without Ray")
    out.mkdir(parents=True, exist_ok=True)
    (out / "trials").mkdir(exist_ok=True)
    if not (out / "sweep.json").exists():
        (out / "sweep.json").write_text(json.dumps({"spec": spec.to_dict(), "along_r": along, "trial_keys": outer,
                                                    "trials": [t.__dict__ for t in trials]}, indent=1, default=str))
    params = []
    for t in trials:
        cfg = trial_config(spec, t.overrides).to_dict()
        tdir = (out / "trials" / t.id).resolve()
        cfg["output"]["dir"] = str(tdir)
        cfg["hooks"]["progress"] = False
        cfg = _absolute(cfg, root)
        tdir.mkdir(parents=True, exist_ok=True)
        with open(tdir / "config.yaml", "w") as f:
            yaml.safe_dump({**cfg, "output": {**cfg["output"], "dir": None}}, f, sort_keys=False)
        every = spec.report_every or max(int(cfg["hooks"]["eval_every"]),
                                         int(cfg["hooks"]["eval_every"]) * (int(cfg["max_iter"]) //
                                                                            (5 * int(cfg["hooks"]["eval_every"])) or 1))
        params.append({"id": t.id, "config": cfg, "out": str(tdir), "report_every": every, "metric": spec.metric,
                       "cwd": str(root), "fail_after": os.environ.get("CIRL_SWEEP_FAIL_AFTER") == t.id})
    print(f"sweep: {sum(len(t.along) for t in trials)} settings x {spec.seeds} seeds in {len(trials)} trial(s); "
          f"along R: {along or 'none'}; separate trials: {outer or 'none'}; engine {engine}; out {out}", flush=True)
    if engine == "ray":
        _run_ray(spec, params, out)
    else:
        for p in params:
            train_trial(p)
    rows = _rows(spec, trials, along, outer, out)
    if not rows:
        raise RuntimeError(f"no trial of {out} finished; continue with resume={out}")
    best = rows[0]
    cfg = best_config(spec, best, keys)
    with open(out / "best.yaml", "w") as f:
        where = ", ".join(f"{k}={best[k]}" for k in keys)
        f.write(f"# the best setting of the sweep in {out} ({spec.metric} {best[spec.metric]:.4g} ± "
                f"{best[spec.metric + '_std']:.2g} over {spec.seeds} seeds, {where})"
                f"\n# python recipes/{_base_name(spec)}.py config={out / 'best.yaml'}\n")
        yaml.safe_dump(cfg, f, sort_keys=False)
    confirmed = None
    if spec.confirm:
        bdir = (out / "best").resolve()
        c = _absolute(json.loads(json.dumps(cfg)), root)
        c["output"]["dir"], c["hooks"]["progress"] = str(bdir), False
        train_trial({"id": "best", "config": c, "out": str(bdir), "report_every": 0, "metric": spec.metric})
        confirmed = json.loads((bdir / "summary.json").read_text())
    write_tables(rows, keys, spec, out, confirmed)
    write_figures(rows, keys, spec, out)
    return {"out": out, "rows": rows, "best": best, "confirmed": confirmed, "trials": trials, "along": along,
            "trial_keys": outer}
