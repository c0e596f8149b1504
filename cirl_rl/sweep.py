"""Old import path of :mod:`cirl_rl.app.sweep` (kept for one release; import ``cirl_rl.app.sweep`` instead)."""

import sys

from cirl_rl.app import sweep as _module

sys.modules[__name__] = _module
