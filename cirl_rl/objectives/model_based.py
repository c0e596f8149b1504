"""Old import path of :mod:`cirl_rl.tabular.objectives.model_based` (kept for one release; import ``cirl_rl.tabular.objectives.model_based`` instead)."""

import sys

from cirl_rl.tabular.objectives import model_based as _module

sys.modules[__name__] = _module
