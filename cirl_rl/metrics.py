"""Old import path of :mod:`cirl_rl.model.metrics` (kept for one release; import ``cirl_rl.model.metrics`` instead)."""

import sys

from cirl_rl.model import metrics as _module

sys.modules[__name__] = _module
