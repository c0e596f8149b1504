"""SGDA-CIRL (Algorithm 2): model-free constrained IRL with soft-Q TD, NPG and Monte Carlo dual steps.

    python recipes/sgda_cirl.py                                   # 10 runs, 6x6 world, until converged (200k at most)
    python recipes/sgda_cirl.py world=envs/lab_maze.json runs=10 optim.eta_q=0.05
    python recipes/sgda_cirl.py config=sgda_cirl_table_b1         # the thesis's Table B.1
    python recipes/sgda_cirl.py world=envs/lab_maze.json expert.demos=robot_demos.pt       # train from recorded demonstrations
    python recipes/sgda_cirl.py max_iter=400000 resume=outputs/sgda_cirl/<stamp>/checkpoint.pt  # continue

Writes into the output folder: TensorBoard events, config.yaml, checkpoint.pt, summary.json, figures.
"""

import sys

from cirl_rl.app.experiment import (
    announce,
    check_training_inputs,
    output_dir_for,
    prepare,
    print_summary,
    resume_from,
    run_cli,
    world_of,
    write_outputs,
)
from cirl_rl.core.config import load_config


def main(argv: list[str], default_config: str = "sgda_cirl") -> dict:
    cfg = load_config(default_config, argv)                  # YAML + key=value overrides
    announce(cfg)                                            # the first line, before the seconds of set-up
    from cirl_rl.app.registry import (
        check_config,
        make_trainer,  # torch and TorchRL: after run_cli checked the inputs
    )

    check_config(cfg, world_of(cfg).gamma)                   # loss, step and option names: before any work
    out = output_dir_for(cfg)
    cmdp, expert, demos, info = prepare(cfg)                 # world, LP sanity check, expert, demonstrations
    trainer = make_trainer(cfg, cmdp, expert, demos, out)     # modules, losses, dual steps, hooks
    if cfg.get("resume"):
        resume_from(trainer, cfg.resume)                     # continue a checkpoint bit-identically
    trainer.run()                                            # Algorithm 2 until max_iter or early stop
    summary = write_outputs(trainer, out, info)              # summary.json, config.yaml, figures
    print_summary(summary, out)
    return summary


if __name__ == "__main__":
    run_cli(main, sys.argv[1:], check=check_training_inputs)  # config, world and files first: exit 2, one line
