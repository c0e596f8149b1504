"""Old import path of :mod:`cirl_rl.core.cli` (kept for one release; import ``cirl_rl.core.cli`` instead)."""

import sys

from cirl_rl.core import cli as _module

sys.modules[__name__] = _module
