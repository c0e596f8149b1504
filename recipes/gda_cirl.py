"""GDA-CIRL (Algorithm 1): model-based gradient descent-ascent with exact soft evaluation and NPG.

    python recipes/gda_cirl.py                                     # L2 ball, 10 runs, 6x6 world
    python recipes/gda_cirl.py config=gda_cirl_table_b1_l1         # Table B.1, L1 ball
    python recipes/gda_cirl.py runs=3 max_iter=5000 projection.kind=l1_ball projection.radius=2

Same outputs as recipes/sgda_cirl.py.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sgda_cirl import main

from cirl_rl.app.experiment import check_training_inputs, run_cli

if __name__ == "__main__":
    run_cli(lambda argv: main(argv, default_config="gda_cirl"), sys.argv[1:],
            check=lambda argv: check_training_inputs(argv, "gda_cirl"))
