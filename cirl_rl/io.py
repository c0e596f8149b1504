"""Old import path of :mod:`cirl_rl.core.io` (kept for one release; import ``cirl_rl.core.io`` instead)."""

import sys

from cirl_rl.core import io as _module

sys.modules[__name__] = _module
