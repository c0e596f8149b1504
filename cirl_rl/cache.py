"""Old import path of :mod:`cirl_rl.core.cache` (kept for one release; import ``cirl_rl.core.cache`` instead)."""

import sys

from cirl_rl.core import cache as _module

sys.modules[__name__] = _module
