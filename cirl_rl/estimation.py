"""Old import path of :mod:`cirl_rl.model.estimation` (kept for one release; import ``cirl_rl.model.estimation`` instead)."""

import sys

from cirl_rl.model import estimation as _module

sys.modules[__name__] = _module
