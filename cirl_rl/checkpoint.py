"""Old import path of :mod:`cirl_rl.model.checkpoint` (kept for one release; import ``cirl_rl.model.checkpoint`` instead)."""

import sys

from cirl_rl.model import checkpoint as _module

sys.modules[__name__] = _module
