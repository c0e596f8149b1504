"""Old import path of :mod:`cirl_rl.model.export` (kept for one release; import ``cirl_rl.model.export`` instead)."""

import sys

from cirl_rl.model import export as _module

sys.modules[__name__] = _module
