"""Old import path of :mod:`cirl_rl.continuous.unicycle` (kept for one release; import ``cirl_rl.continuous.unicycle`` instead)."""

import sys

from cirl_rl.continuous import unicycle as _module

sys.modules[__name__] = _module
