"""Old import path of :mod:`cirl_rl.model.transfer` (kept for one release; import ``cirl_rl.model.transfer`` instead)."""

import sys

from cirl_rl.model import transfer as _module

sys.modules[__name__] = _module
