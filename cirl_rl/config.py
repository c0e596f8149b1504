"""Old import path of :mod:`cirl_rl.core.config` (kept for one release; import ``cirl_rl.core.config`` instead)."""

import sys

from cirl_rl.core import config as _module

sys.modules[__name__] = _module
