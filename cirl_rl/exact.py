"""Old import path of :mod:`cirl_rl.model.exact` (kept for one release; import ``cirl_rl.model.exact`` instead)."""

import sys

from cirl_rl.model import exact as _module

sys.modules[__name__] = _module
