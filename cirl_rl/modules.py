"""Old import path of :mod:`cirl_rl.model.modules` (kept for one release; import ``cirl_rl.model.modules`` instead)."""

import sys

from cirl_rl.model import modules as _module

sys.modules[__name__] = _module
