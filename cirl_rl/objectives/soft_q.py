"""Old import path of :mod:`cirl_rl.tabular.objectives.soft_q` (kept for one release; import ``cirl_rl.tabular.objectives.soft_q`` instead)."""

import sys

from cirl_rl.tabular.objectives import soft_q as _module

sys.modules[__name__] = _module
