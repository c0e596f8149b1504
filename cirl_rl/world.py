"""Old import path of :mod:`cirl_rl.model.world` (kept for one release; import ``cirl_rl.model.world`` instead)."""

import sys

from cirl_rl.model import world as _module

sys.modules[__name__] = _module
