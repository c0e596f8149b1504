"""Old import path of :mod:`cirl_rl.core.averaging` (kept for one release; import ``cirl_rl.core.averaging`` instead)."""

import sys

from cirl_rl.core import averaging as _module

sys.modules[__name__] = _module
