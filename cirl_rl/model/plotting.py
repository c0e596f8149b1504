"""Figures: gridworlds with reward, policy, constraints and exits; training curves; comparisons.

Every function draws into a :class:`matplotlib.figure.Figure` made without ``pyplot`` (so
nothing depends on the interactive backend, nothing leaks in pyplot's figure registry, and
headless runs need no ``MPLBACKEND=Agg``), returns that figure, and, given ``path=``, writes it
atomically (a temporary file beside ``path``, then ``os.replace``: a reader never sees a
half-written PNG). Nothing calls ``plt.show`` unless ``show=True`` is passed.

Gridworlds are drawn in the **world frame, in metres** (``World.cell_to_metres``; x to the
right, y up), so the robot layer can overlay measured paths on the same axes with
``ax.plot(x, y)`` or :func:`plot_trajectory`. Cell ``(i, j)`` is the square of side
``gridsize`` centred on ``cell_to_metres(i, j)``; state ``s = i * ny + j``.

What a gridworld figure shows (thesis Figs. 3.5, 4.1-4.6):

* cell colour: the reward. A state reward ``[S]`` is drawn as is. A state-action reward
  ``[S, A]`` is reduced per state by ``reward_reduce``: ``"mean"`` over actions (the default;
  equal to the state reward when the reward is state-only), ``"max"`` or ``"min"`` over
  actions, or one action (its index or name, e.g. ``"UP"``: "the reward value for the specified
  action" of Figs. 4.3-4.4). The colourbar label says which.
* arrows: a policy ``[S, A]``. One arrow per action, from the cell centre along the action's
  move, its length proportional to the action's probability (probability 1 reaches
  ``arrow_scale`` cell sides); actions with probability ``<= arrow_threshold`` and exit
  states (absorbing, their policy is meaningless) are skipped. A move ``(0, 0)`` (stay) is a
  ring whose size grows with its probability instead of an arrow. A deterministic policy may be
  given as ``[S]`` integer actions.
* constrained cells: hatched, red ``//`` for the first constraint; with several constraints
  each id gets its own colour and hatch and a legend names them. A cell in two constraints
  carries both hatches (one patch per (cell, constraint) pair).
* exits: a green border and a green ``E``.

Artists carry ``gid`` labels so that tests and callers can find them: ``"reward"`` (the
image), ``"policy"`` (the quiver), ``"policy-stay"``, ``"constraint:<id>"`` (one rectangle per
constrained cell), ``"exit"`` (one rectangle per exit), ``"exit-label"``, ``"trajectory"``,
``"trajectory-start"``, ``"trajectory-end"``, ``"grid"``.

Examples:
    >>> from cirl_rl.model.world import load_world
    >>> from cirl_rl.model.cmdp import TabularCMDP
    >>> import numpy as np
    >>> world = load_world("envs/gridworld_6x6.json")
    >>> cmdp = TabularCMDP.from_world(world)
    >>> pi = np.full((world.n_states, world.n_actions), 1 / world.n_actions)
    >>> fig = plot_world(world, reward=cmdp.r, policy=pi, title="6x6 gridworld")
    >>> fig = plot_curves({"loss": np.random.rand(3, 50)}, log=["loss"])

The functions live next to this module, one concept each: :mod:`.plotting_inputs` (the argument checks,
:func:`reduce_reward`), :mod:`.plotting_figure` (figures, :func:`save_figure`), :mod:`.plotting_grid`
(:func:`plot_world`, :func:`plot_trajectory`), :mod:`.plotting_comparison` (:func:`plot_comparison`) and
:mod:`.plotting_curves` (:func:`plot_curves`); every name is importable from here.
"""

from __future__ import annotations

from .plotting_comparison import _PANEL_KEYS, _PANEL_OPTIONS, plot_comparison  # noqa: F401
from .plotting_curves import _log_keys, _short_number, plot_curves  # noqa: F401
from .plotting_figure import (  # noqa: F401
    _SAVE_FORMATS,
    _cell_points,
    _colorbar,
    _finish,
    _grid_inches,
    _new_figure,
    _text_colour,
    save_figure,
)
from .plotting_grid import _ARROW_GAP, CONSTRAINT_STYLES, EXIT_COLOUR, _draw_world, plot_trajectory, plot_world  # noqa: F401
from .plotting_inputs import (  # noqa: F401
    _as_world,
    _check_policy,
    _check_reward,
    _to_numpy,
    _trajectory_xy,
    reduce_reward,
)

__all__ = [
    "plot_comparison",
    "plot_curves",
    "plot_trajectory",
    "plot_world",
    "reduce_reward",
    "save_figure",
]
# (the noqa: F401 imports keep every name this module held before the split importable from here)
