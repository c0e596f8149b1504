"""Old import path of :mod:`cirl_rl.model.demos` (kept for one release; import ``cirl_rl.model.demos`` instead)."""

import sys

from cirl_rl.model import demos as _module

sys.modules[__name__] = _module
