"""Old import path of :mod:`cirl_rl.core.hooks` (kept for one release; import ``cirl_rl.core.hooks`` instead)."""

import sys

from cirl_rl.core import hooks as _module

sys.modules[__name__] = _module
