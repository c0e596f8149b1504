"""Old import path of :mod:`cirl_rl.tabular.objectives.npg` (kept for one release; import ``cirl_rl.tabular.objectives.npg`` instead)."""

import sys

from cirl_rl.tabular.objectives import npg as _module

sys.modules[__name__] = _module
