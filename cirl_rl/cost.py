"""Old import path of :mod:`cirl_rl.model.cost` (kept for one release; import ``cirl_rl.model.cost`` instead)."""

import sys

from cirl_rl.model import cost as _module

sys.modules[__name__] = _module
