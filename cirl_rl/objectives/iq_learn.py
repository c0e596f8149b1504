"""Old import path of :mod:`cirl_rl.tabular.objectives.iq_learn` (kept for one release; import ``cirl_rl.tabular.objectives.iq_learn`` instead)."""

import sys

from cirl_rl.tabular.objectives import iq_learn as _module

sys.modules[__name__] = _module
