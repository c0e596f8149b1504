"""Old import path of :mod:`cirl_rl.continuous.gym_unicycle` (kept for one release; import ``cirl_rl.continuous.gym_unicycle`` instead)."""

import sys

from cirl_rl.continuous import gym_unicycle as _module

sys.modules[__name__] = _module
