"""Slow tier: the issue's quality targets on the 6x6 world with the default configs (CIRL_RUN_SLOW=1).

The default tier checks that the algorithms learn on a tiny world; these check the real targets at the real
scale, as bench/bench_quality.py reports them. Each is a ``learning_checks`` function (seed 0 here; seeds 0-9 and
1 or 2 threads: ``python bench/bench_seeds.py --slow``).
"""

import pytest
from learning_checks import SLOW_CHECKS, assert_margins

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", [n for n in SLOW_CHECKS if n != "ppo_transfer"])
def test_slow_learning_check(name):
    assert_margins(SLOW_CHECKS[name](0))
