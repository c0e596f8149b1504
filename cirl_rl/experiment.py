"""Old import path of :mod:`cirl_rl.app.experiment` (kept for one release; import ``cirl_rl.app.experiment`` instead)."""

import sys

from cirl_rl.app import experiment as _module

sys.modules[__name__] = _module
