"""Running the trials of a sweep (:mod:`cirl_rl.app.sweep`): one trial trained in this process
(:func:`train_trial`), as a Ray Tune function trainable (:func:`tune_trainable`, reporting with checkpoints and
resuming from them), and all of them on Ray Tune (local or a cluster, ASHA optional).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..core.config import Config
from .sweep_spec import SweepSpec

__all__ = ["train_trial", "tune_trainable"]

#: summary metric -> the history key the trainer evaluates as it goes (intermediate reports, ASHA)
_HISTORY = {"occupancy_l1_exact_expert": "occupancy_l1", "occupancy_l1_empirical_expert": "occupancy_l1_empirical",
            "reward_distance": "reward_distance", "constraint_violation": "constraint_violation",
            "reward_gap": "reward_gap"}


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
