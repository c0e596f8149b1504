"""Old import path of :mod:`cirl_rl.model.plotting` (kept for one release; import ``cirl_rl.model.plotting`` instead)."""

import sys

from cirl_rl.model import plotting as _module

sys.modules[__name__] = _module
