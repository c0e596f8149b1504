"""Old import path of :mod:`cirl_rl.core.dual` (kept for one release; import ``cirl_rl.core.dual`` instead)."""

import sys

from cirl_rl.core import dual as _module

sys.modules[__name__] = _module
