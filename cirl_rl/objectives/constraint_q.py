"""Old import path of :mod:`cirl_rl.tabular.objectives.constraint_q` (kept for one release; import ``cirl_rl.tabular.objectives.constraint_q`` instead)."""

import sys

from cirl_rl.tabular.objectives import constraint_q as _module

sys.modules[__name__] = _module
