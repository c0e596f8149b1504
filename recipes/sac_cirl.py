"""SAC-CIRL: constrained IRL for continuous control, the Jetbot as a unicycle in a world's room.

    python recipes/sac_cirl.py                               # 5 runs on the 6x6 world in metres
    python recipes/sac_cirl.py config=sac_cirl_lab           # the lab maze (walls are solid)
    python recipes/sac_cirl.py sac.reward=env                # plain SAC on the true reward (the baseline)
    python recipes/sac_cirl.py max_iter=200000 resume=outputs/sac_cirl/<stamp>/checkpoint.pt   # continue

The same loop as SGDA-CIRL (cirl_rl/trainer.py), with other pieces: TorchRL's SACLoss on the learned
Lagrangian reward r_w - xi^T psi (relabelled at sampling time), and the same dual steps on w and xi, fed
discounted feature and cost expectations from the actor's episodes and the tracking expert's demonstrations.
Writes into the output folder: TensorBoard events, config.yaml, checkpoint.pt, summary.json, figures.
"""

import sys

from cirl_rl.app.experiment import announce, check_training_inputs, output_dir_for, resume_from, run_cli, world_of
from cirl_rl.core.config import load_config


def main(argv: list[str], default_config: str = "sac_cirl") -> dict:
    cfg = load_config(default_config, argv)                  # YAML + key=value overrides
    announce(cfg)                                            # the first line, before the seconds of set-up
    from cirl_rl.app.continuous_experiment import prepare_continuous, print_continuous_summary, write_continuous_outputs
    from cirl_rl.app.registry import check_config, make_trainer

    check_config(cfg, world_of(cfg).gamma)                   # feature class, dual steps, env params
    out = output_dir_for(cfg)
    cmdp, expert, demos, info = prepare_continuous(cfg)      # world, LP check, tabular expert, tracked demos
    trainer = make_trainer(cfg, cmdp, expert, demos, out)     # env, actor, critics, SACLoss, dual steps, hooks
    if cfg.get("resume"):
        resume_from(trainer, cfg.resume)
    trainer.run()
    summary = write_continuous_outputs(trainer, out, info)   # summary.json, config.yaml, figures
    print_continuous_summary(summary, out)
    return summary


if __name__ == "__main__":
    run_cli(main, sys.argv[1:], check=lambda a: check_training_inputs(a, "sac_cirl"))
