"""Old import path of :mod:`cirl_rl.model.bag_demos` (kept for one release; import ``cirl_rl.model.bag_demos`` instead)."""

import sys

from cirl_rl.model import bag_demos as _module

sys.modules[__name__] = _module
