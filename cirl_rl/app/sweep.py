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
"""

from __future__ import annotations

import csv
import datetime as _dt
import itertools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..core.config import Config, ConfigError, load_config
from ..core.schema import PER_RUN_KEYS, field_meta

__all__ = ["METRICS", "SweepSpec", "Trial", "parse_args", "plan", "ray_available", "run_sweep", "tune_trainable"]

#: the summary.json metrics reported per setting (the first is the default ``metric``)
METRICS = ("occupancy_l1_exact_expert", "reward_distance", "constraint_violation", "best_response_occupancy_l1",
           "occupancy_l1_empirical_expert", "reward_gap")
#: summary metric -> the history key the trainer evaluates as it goes (intermediate reports, ASHA)
_HISTORY = {"occupancy_l1_exact_expert": "occupancy_l1", "occupancy_l1_empirical_expert": "occupancy_l1_empirical",
            "reward_distance": "reward_distance", "constraint_violation": "constraint_violation",
            "reward_gap": "reward_gap"}
INSTALL = 'pip install -e ".[sweep]"  (Ray Tune, pinned in constraints.txt: pip install -c constraints.txt ...)'

_OPTIONS = {"base": str, "seeds": int, "samples": int, "sweep_seed": int, "metric": str, "mode": str, "out": str,
            "resume": str, "engine": str, "ray.address": str, "ray.num_cpus": int, "ray.cpus_per_trial": float,
            "asha": bool, "asha.grace": int, "report_every": int, "confirm": bool, "along_r": bool}


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
        from ray import tune  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass
class SweepSpec:
    """What ``recipes/sweep.py`` was asked: the base config and its fixed overrides, the swept keys, the options."""

    base: str = "sgda_cirl"
    fixed: list[str] = field(default_factory=list)
    grid: dict[str, list] = field(default_factory=dict)
    random: dict[str, list] = field(default_factory=dict)
    seeds: int = 5
    samples: int = 0
    sweep_seed: int = 0
    metric: str = METRICS[0]
    mode: str = "min"
    out: str | None = None
    resume: str | None = None
    engine: str = "auto"
    ray: dict[str, Any] = field(default_factory=lambda: {"address": None, "num_cpus": None, "cpus_per_trial": 1.0})
    asha: bool = False
    asha_grace: int = 0
    report_every: int = 0
    confirm: bool = True
    along_r: bool = True

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d.pop("resume")
        return d


#: the sweep options' ranges (beside their types in _OPTIONS): (lower bound, inclusive)
_RANGES = {"seeds": 1, "samples": 1, "sweep_seed": 0, "ray.num_cpus": 1, "asha.grace": 1, "report_every": 1}


def _option_value(arg: str, k: str, val):
    """A sweep option's value, checked as the training schema checks a key: its type (an int option refuses a
    fraction, every number must be finite) and its range."""
    import math

    typ = _OPTIONS[k]
    if typ is bool:
        if not isinstance(val, bool):
            raise ConfigError(f"sweep argument '{arg}': {k} expects true/false")
        return val
    if val is None:
        if k in ("out", "resume", "ray.address"):
            return None
        raise ConfigError(f"sweep argument '{arg}': {k} needs a value")
    if typ is str:
        if not isinstance(val, (str, int, float)) or isinstance(val, bool) or not str(val).strip():
            raise ConfigError(f"sweep argument '{arg}': {k} expects a name or a path, got {val!r}")
        return str(val)
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
        raise ConfigError(f"sweep argument '{arg}': {k} expects a finite number, got {val!r}")
    if typ is int:
        if not float(val).is_integer():
            raise ConfigError(f"sweep argument '{arg}': {k} expects a whole number, got {val!r}")
        val = int(val)
        if k in _RANGES and val < _RANGES[k]:
            raise ConfigError(f"sweep argument '{arg}': {k} must be >= {_RANGES[k]}, got {val}")
        return val
    val = float(val)
    if not val > 0:
        raise ConfigError(f"sweep argument '{arg}': {k} must be > 0, got {val:g}")
    return val


def parse_args(argv: list[str]) -> SweepSpec:
    """``grid.<key>=[v1,v2,...]``, ``random.<key>=[lo,hi]`` (or ``[lo,hi,log|uniform]``, or a list of choices for a
    non-numeric key), the options of :class:`SweepSpec` (``seeds=5``, ``samples=20``, ``metric=...``, ``mode=min``,
    ``out=...``, ``resume=<out>``, ``engine=auto|ray|serial``, ``ray.address=auto``, ``ray.num_cpus=2``, ``asha=true``,
    ``confirm=false``, ``along_r=false``), and any other ``key=value``: an override of the base config."""
    from ..core.config import check_no_repeats

    spec = SweepSpec()
    check_no_repeats(argv)
    keys = [a.split("=", 1)[0].strip() for a in argv if "=" in a]
    if "out" in keys and "output.dir" in keys:
        raise ConfigError("sweep arguments 'out' and 'output.dir' name the same folder; give one of them")
    samples_given = False
    for arg in argv:
        if "=" not in arg:
            raise ConfigError(f"sweep argument '{arg}': expected key=value, e.g. grid.optim.eta_w=[0.1,0.3] or seeds=5")
        k, v = arg.split("=", 1)
        k = k.strip()
        if k == "output.dir":          # the other recipes' name for the output folder: the sweep's out=
            k = "out"
        try:
            val = yaml.safe_load(v) if v != "" else None
        except yaml.YAMLError:
            val = v
        if k.startswith(("grid.", "random.")):
            kind, key = k.split(".", 1)
            if not isinstance(val, list) or not val:
                raise ConfigError(f"sweep argument '{arg}': {kind}.{key} takes a list, e.g. {kind}.{key}=[0.1,0.3]")
            if key in spec.grid or key in spec.random:
                raise ConfigError(f"sweep argument '{arg}': {key} is swept twice")
            if field_meta(key) is None:
                load_config("sgda_cirl", [f"{key}={json.dumps(val[0])}"])  # raises the unknown-key error
            (spec.grid if kind == "grid" else spec.random)[key] = val
        elif k in _OPTIONS:
            val = _option_value(arg, k, val)
            samples_given |= k == "samples"
            if k.startswith("ray."):
                spec.ray[k[4:]] = val
            elif k == "asha.grace":
                spec.asha_grace = val
            else:
                setattr(spec, k, val)
        else:
            spec.fixed.append(arg)
    if spec.seeds < 1:
        raise ConfigError(f"sweep option 'seeds' must be >= 1, got {spec.seeds}")
    if spec.mode not in ("min", "max"):
        raise ConfigError(f"sweep option 'mode' must be min or max, got {spec.mode!r}")
    if spec.metric not in METRICS:
        raise ConfigError(f"sweep option 'metric': unknown {spec.metric!r}; choose one of {list(METRICS)}")
    if spec.engine not in ("auto", "ray", "serial"):
        raise ConfigError(f"sweep option 'engine' must be auto, ray or serial, got {spec.engine!r}")
    if spec.random and not samples_given:
        spec.samples = 10
    if samples_given and not spec.random:
        raise ConfigError("sweep option 'samples' counts random.<key> draws, but no key is drawn; add "
                          "random.<key>=[lo,hi] or drop samples")
    if not spec.grid and not spec.random and spec.resume is None:
        raise ConfigError("a sweep needs at least one swept key: grid.<key>=[...] or random.<key>=[lo,hi]")
    return spec


# ----------------------------------------------------------------------------- the plan
def _log_scale(key: str) -> bool:
    leaf = key.rsplit(".", 1)[-1]
    return leaf.startswith("eta_") or leaf in ("schedule_t0", "beta")


def _random_points(spec: SweepSpec) -> list[dict]:
    if not spec.random:
        return [{}]
    rng = np.random.default_rng(spec.sweep_seed)
    points = []
    for _ in range(spec.samples):
        p = {}
        for key, rng_spec in spec.random.items():
            nums = [x for x in rng_spec[:2] if isinstance(x, (int, float)) and not isinstance(x, bool)]
            if len(nums) == 2 and len(rng_spec) <= 3:
                lo, hi = float(nums[0]), float(nums[1])
                how = rng_spec[2] if len(rng_spec) == 3 else ("log" if _log_scale(key) else "uniform")
                if how not in ("log", "uniform"):
                    raise ConfigError(f"sweep argument 'random.{key}': the third entry is log or uniform, got {how!r}")
                if how == "log" and not (0 < lo <= hi):
                    raise ConfigError(f"sweep argument 'random.{key}': a log-uniform range needs 0 < lo <= hi")
                x = math.exp(rng.uniform(math.log(lo), math.log(hi))) if how == "log" else rng.uniform(lo, hi)
                meta = field_meta(key) or {}
                p[key] = int(round(x)) if meta.get("kind") == "int" else float(f"{x:.6g}")
            else:
                p[key] = rng_spec[int(rng.integers(len(rng_spec)))]
        points.append(p)
    return points


def settings(spec: SweepSpec) -> list[dict]:
    """Every setting of the sweep: the grid's product, times the random samples (``sweep_seed``)."""
    keys = list(spec.grid)
    grid = [dict(zip(keys, vals)) for vals in itertools.product(*(spec.grid[k] for k in keys))] or [{}]
    return [{**g, **r} for g in grid for r in _random_points(spec)]


@dataclass
class Trial:
    """One process's worth of the sweep: the values of the keys that cannot ride along R, and the settings of the
    keys that do (one per group of ``seeds`` runs)."""

    id: str
    fixed: dict[str, Any]
    along: list[dict[str, Any]]
    overrides: list[str]

    def runs_of(self, g: int, seeds: int) -> slice:
        return slice(g * seeds, (g + 1) * seeds)


def _ov(key: str, value: Any) -> str:
    return f"{key}={json.dumps(value)}"


def _base_name(spec: SweepSpec) -> str:
    return "q_cirl" if spec.base.startswith("q_cirl") else ("gda_cirl" if spec.base.startswith("gda") else "sgda_cirl")


def trial_config(spec: SweepSpec, overrides: list[str]) -> Config:
    """The resolved config of a trial (``config=<base>`` + the fixed overrides + the trial's own)."""
    return load_config(_base_name(spec), [f"config={spec.base}", *spec.fixed, *overrides])


def _along_keys(spec: SweepSpec, swept: list[str]) -> list[str]:
    """The swept keys that ride along R for this base (the learner holds them as ``[R]`` arrays)."""
    if not spec.along_r:
        return []
    along = [k for k in swept if k in PER_RUN_KEYS]
    if not along:
        return along
    from .registry import check_config

    while along:  # keys the learner refuses as lists (e.g. Q-CIRL's beta) become trial keys
        cfg = trial_config(spec, [_ov(k, [spec.grid.get(k, spec.random.get(k))[0]] * 2) for k in along] + ["runs=2"])
        try:
            check_config(cfg)
            return along
        except ConfigError as e:
            bad = [k for k in along if f"'{k}'" in str(e)]
            if not bad:
                raise
            along.remove(bad[0])
    return along


def plan(spec: SweepSpec) -> tuple[list[Trial], list[str], list[str]]:
    """``(trials, along_keys, trial_keys)``: the settings grouped into trials by the keys that cannot ride along R."""
    pts = settings(spec)
    swept = list(spec.grid) + list(spec.random)
    along = _along_keys(spec, swept)
    outer = [k for k in swept if k not in along]
    groups: dict[str, tuple[dict, list[dict]]] = {}
    for p in pts:
        fixed = {k: p[k] for k in outer}
        groups.setdefault(json.dumps(fixed, sort_keys=True), (fixed, []))[1].append({k: p[k] for k in along})
    trials = []
    for i, (fixed, al) in enumerate(groups.values()):
        ov = [_ov(k, v) for k, v in fixed.items()]
        if along:
            ov += [_ov(k, [s[k] for s in al]) for k in along]
        ov.append(f"runs={len(al) * spec.seeds}")
        trial_config(spec, ov)  # every trial's config is checked before anything runs
        trials.append(Trial(id=f"t{i:03d}", fixed=fixed, along=al, overrides=ov))
    return trials, along, outer


# ----------------------------------------------------------------------------- one trial
def _absolute(cfg: dict, root: Path) -> dict:
    """Paths of the config made absolute (Ray's workers may run elsewhere)."""
    for key in ("world",):
        if cfg.get(key) and not Path(cfg[key]).is_absolute() and (root / cfg[key]).exists():
            cfg[key] = str((root / cfg[key]).resolve())
    if cfg["expert"].get("demos") and not Path(cfg["expert"]["demos"]).is_absolute():
        cfg["expert"]["demos"] = str((root / cfg["expert"]["demos"]).resolve())
    return cfg


def train_trial(params: dict, report=None, checkpoint_dir: str | None = None) -> dict:
    """Train one trial: ``params`` = ``{"id", "config", "out", "report_every", "metric"}``. ``report(metrics,
    checkpoint_path)`` is called every ``report_every`` iterations and at the end; ``checkpoint_dir``: a folder
    holding the ``checkpoint.pt`` to continue. Writes ``summary.json`` (and the recipe's other outputs) into ``out``."""
    from ..core.hooks import Hook
    from ..core.schema import validate
    from .experiment import prepare, resume_from, write_outputs
    from .registry import make_trainer

    out = Path(params["out"])
    done = out / "summary.json"
    metric = params["metric"]
    if done.exists():  # finished before an interruption: not run again
        s = json.loads(done.read_text())
        res = {"score": s[metric]["mean"], "done": True, "iteration": s["iterations"]}
        if report is not None:
            report(res, None)
        return res
    cfg = Config.wrap(validate(params["config"]))
    every = int(params.get("report_every") or 0)
    hist = _HISTORY.get(metric, "occupancy_l1")

    class _Report(Hook):
        def after_iteration(self, trainer, it, info):
            if report is None or not every or (it + 1) % every or trainer.iteration >= trainer.max_iter:
                return False
            import tempfile

            import torch

            with tempfile.TemporaryDirectory() as d:
                torch.save(trainer.checkpoint(), Path(d) / "checkpoint.pt")
                score = float(np.mean(trainer.history[hist][-1])) if trainer.history.get(hist) else float("nan")
                report({"score": score, "done": False, "iteration": trainer.iteration}, d)
            return False

    cmdp, expert, demos, info = prepare(cfg)
    out.mkdir(parents=True, exist_ok=True)
    trainer = make_trainer(cfg, cmdp, expert, demos, out, hooks=[_Report()])
    if checkpoint_dir is not None and (Path(checkpoint_dir) / "checkpoint.pt").exists():
        resume_from(trainer, Path(checkpoint_dir) / "checkpoint.pt")
    trainer.run()
    summary = write_outputs(trainer, out, info)
    if params.get("fail_after"):  # tests (CIRL_SWEEP_FAIL_AFTER=<trial id>): an interruption right after this trial
        raise RuntimeError(f"CIRL_SWEEP_FAIL_AFTER={params['id']}: simulated interruption")
    res = {"score": summary[metric]["mean"], "done": True, "iteration": summary["iterations"]}
    if report is not None:
        report(res, None)
    return res


def tune_trainable(config: dict) -> None:
    """The Ray Tune function trainable: one trial (``config["trial"]``), reporting ``score`` (the trial's mean
    metric) with a checkpoint every ``report_every`` iterations, continuing from ``tune.get_checkpoint()``."""
    from ray import tune

    params = config["trial"]
    os.chdir(params["cwd"])
    import torch

    torch.set_num_threads(1)

    def report(metrics, ckpt_dir):
        if ckpt_dir is None:
            tune.report(metrics)
        else:
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(ckpt_dir))

    ck = tune.get_checkpoint()
    if ck is None:
        train_trial(params, report)
        return
    with ck.as_directory() as d:
        train_trial(params, report, checkpoint_dir=d)


def _run_ray(spec: SweepSpec, params: list[dict], out: Path) -> None:
    import ray
    from ray import tune

    addr = spec.ray.get("address")
    if not ray.is_initialized():
        if addr:
            ray.init(address=addr)
        else:
            ray.init(num_cpus=int(spec.ray.get("num_cpus") or os.cpu_count() or 1), object_store_memory=int(2e8),
                     include_dashboard=False, log_to_driver=False)
    trainable = tune.with_resources(tune_trainable, {"cpu": float(spec.ray.get("cpus_per_trial") or 1.0)})
    path = out.resolve() / "ray"
    if tune.Tuner.can_restore(str(path)):
        tuner = tune.Tuner.restore(str(path), trainable, resume_unfinished=True, resume_errored=True)
    else:
        scheduler = None
        if spec.asha:
            from ray.tune.schedulers import ASHAScheduler

            scheduler = ASHAScheduler(time_attr="training_iteration", grace_period=max(1, spec.asha_grace or 1))
        tuner = tune.Tuner(trainable, param_space={"trial": tune.grid_search(params)},
                           tune_config=tune.TuneConfig(metric="score", mode=spec.mode, scheduler=scheduler),
                           run_config=tune.RunConfig(storage_path=str(out.resolve()), name="ray",
                                                     failure_config=tune.FailureConfig(max_failures=0), verbose=1))
    grid = tuner.fit()
    errors = [str(r.error).splitlines()[0] for r in grid if r.error is not None]
    if errors:
        raise RuntimeError(f"{len(errors)} trial(s) failed ({errors[0]}); continue the sweep with resume={out}")


# ----------------------------------------------------------------------------- results
def _rows(spec: SweepSpec, trials: list[Trial], along: list[str], outer: list[str], out: Path) -> list[dict]:
    rows = []
    for t in trials:
        path = out / "trials" / t.id / "summary.json"
        if not path.exists():
            continue  # stopped early by ASHA before it wrote a summary, or failed
        s = json.loads(path.read_text())
        for g, setting in enumerate(t.along):
            sl = t.runs_of(g, spec.seeds)
            row = {**t.fixed, **setting, "trial": t.id, "runs": f"{sl.start}-{sl.stop - 1}"}
            for m in METRICS:
                x = np.asarray(s[m]["per_run"][sl], dtype=np.float64)
                row[m] = float(x.mean())
                row[m + "_std"] = float(x.std())
            rows.append(row)
    rows.sort(key=lambda r: r[spec.metric] if spec.mode == "min" else -r[spec.metric])
    return rows


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def write_tables(rows: list[dict], keys: list[str], spec: SweepSpec, out: Path, confirmed: dict | None) -> None:
    cols = keys + [c for m in METRICS for c in (m, m + "_std")] + ["trial", "runs"]
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c) for c in cols})
    shown = [spec.metric] + [m for m in METRICS[:4] if m != spec.metric]
    lines = [f"Sweep of {', '.join(keys)} on {spec.base}: {len(rows)} settings x {spec.seeds} seeds, "
             f"mean ± std over seeds, best {spec.metric} ({spec.mode}) first.", "",
             "| " + " | ".join(keys + shown + ["trial"]) + " |", "|" + "---|" * (len(keys) + len(shown) + 1)]
    for r in rows:
        cells = [_fmt(r[k]) for k in keys] + [f"{r[m]:.4g} ± {r[m + '_std']:.2g}" for m in shown]
        lines.append("| " + " | ".join(cells + [f"{r['trial']} (runs {r['runs']})"]) + " |")
    if confirmed:
        lines += ["", f"best.yaml run on its own ({spec.seeds} runs, `best/summary.json`): " + ", ".join(
            f"{m} {confirmed[m]['mean']:.4g} ± {confirmed[m]['std']:.2g}" for m in shown)]
    (out / "results.md").write_text("\n".join(lines) + "\n")


def write_figures(rows: list[dict], keys: list[str], spec: SweepSpec, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = spec.metric
    num = [k for k in keys if all(isinstance(r[k], (int, float)) and not isinstance(r[k], bool) for r in rows)]
    num = [k for k in num if k in spec.grid] + [k for k in num if k not in spec.grid]  # heat map: grid keys first
    fig, axes = plt.subplots(1, max(len(keys), 1), figsize=(4.2 * max(len(keys), 1), 3.4), squeeze=False)
    for ax, k in zip(axes[0], keys):
        vals = sorted({r[k] for r in rows}, key=lambda v: (isinstance(v, str), v))
        pos = {v: (v if k in num else i) for i, v in enumerate(vals)}
        xs = [pos[v] for v in vals]
        ax.errorbar([pos[r[k]] for r in rows], [r[m] for r in rows], yerr=[r[m + "_std"] for r in rows], fmt="o",
                    ms=3, alpha=0.45, capsize=2, label=f"settings (± std over {spec.seeds} seeds)")
        if len(rows) > len(vals):  # a grid: each value has several settings; their mean over the other keys
            ax.plot(xs, [np.mean([r[m] for r in rows if r[k] == v]) for v in vals], "k-o", ms=4,
                    label="mean over the other keys")
        if k in num and min(xs) > 0 and max(xs) / min(xs) >= 10:
            ax.set_xscale("log")
        if k not in num:
            ax.set_xticks(xs, [str(v) for v in vals], rotation=20)
        ax.set_xlabel(k)
        ax.set_ylabel(m)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "sweep.png", dpi=120)
    plt.close(fig)
    if len(num) >= 2:
        a, b = num[:2]
        va, vb = sorted({r[a] for r in rows}), sorted({r[b] for r in rows})
        if 1 < len(va) * len(vb) <= len(rows):  # a grid over them (random samples rarely share a value)
            H = np.full((len(vb), len(va)), np.nan)
            for i, y in enumerate(vb):
                for j, x in enumerate(va):
                    sel = [r[m] for r in rows if r[a] == x and r[b] == y]
                    if sel:
                        H[i, j] = np.mean(sel)
            fig, ax = plt.subplots(figsize=(1.0 + 0.9 * len(va), 0.8 + 0.7 * len(vb)))
            im = ax.imshow(H, origin="lower", cmap="viridis_r" if spec.mode == "min" else "viridis", aspect="auto")
            lo, hi = np.nanmin(H), np.nanmax(H)
            for i in range(len(vb)):
                for j in range(len(va)):
                    if np.isfinite(H[i, j]):
                        v = (H[i, j] - lo) / (hi - lo) if hi > lo else 0.5
                        light = v < 0.5 if spec.mode == "min" else v > 0.5      # yellow end of the colour map
                        ax.text(j, i, f"{H[i, j]:.3g}", ha="center", va="center", fontsize=7,
                                color="k" if light else "w")
            ax.set_xticks(range(len(va)), [_fmt(v) for v in va])
            ax.set_yticks(range(len(vb)), [_fmt(v) for v in vb])
            ax.set_xlabel(a)
            ax.set_ylabel(b)
            fig.colorbar(im, ax=ax, label=m)
            ax.set_title(f"{m}, mean over {spec.seeds} seeds" + (" and the other keys" if len(keys) > 2 else ""),
                         fontsize=8)
            fig.tight_layout()
            fig.savefig(out / "heatmap.png", dpi=120)
            plt.close(fig)


def best_config(spec: SweepSpec, row: dict, keys: list[str]) -> dict:
    """The best setting as a complete config of scalars, ``runs = seeds`` (``best.yaml``)."""
    cfg = trial_config(spec, [_ov(k, row[k]) for k in keys] + [f"runs={spec.seeds}"]).to_dict()
    cfg["output"]["dir"] = None
    cfg["config_name"] = f"{cfg.get('config_name') or 'sweep'}_best"
    return cfg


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
