"""Old import path of :mod:`cirl_rl.core.schedule` (kept for one release; import ``cirl_rl.core.schedule`` instead)."""

import sys

from cirl_rl.core import schedule as _module

sys.modules[__name__] = _module
