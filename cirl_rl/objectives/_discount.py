"""Old import path of :mod:`cirl_rl.tabular.objectives._discount` (kept for one release; import ``cirl_rl.tabular.objectives._discount`` instead)."""

import sys

from cirl_rl.tabular.objectives import _discount as _module

sys.modules[__name__] = _module
