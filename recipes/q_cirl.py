"""Q-CIRL (Algorithm 3): IQ-Learn's objective on Q_r, a constraint critic Q_Psi and the dual step on xi.

    python recipes/q_cirl.py                                  # 10 runs, 6x6 world, until converged (a reward head)
    python recipes/q_cirl.py config=q_cirl_implicit           # the thesis's free Q_r, chi2 (its reward holds the cost)
    python recipes/q_cirl.py config=q_cirl_table_b1           # the thesis's Table B.1
    python recipes/q_cirl.py config=q_cirl_implicit loss.q_kwargs.alpha=1.0 optim.eta_q=2   # any key can be overridden

The same loop and outputs as recipes/sgda_cirl.py: only the config differs.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sgda_cirl import main

from cirl_rl.app.experiment import check_training_inputs, run_cli

if __name__ == "__main__":
    run_cli(lambda argv: main(argv, default_config="q_cirl"), sys.argv[1:],
            check=lambda argv: check_training_inputs(argv, "q_cirl"))
