"""Old import path of :mod:`cirl_rl.model.features` (kept for one release; import ``cirl_rl.model.features`` instead)."""

import sys

from cirl_rl.model import features as _module

sys.modules[__name__] = _module
