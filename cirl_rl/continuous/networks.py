"""The actor and critic networks of SAC-CIRL, one independent network per run, ``R`` in front.

The tabular learners hold ``R`` runs as one set of tensors (``Q[R, S, A]``); the neural ones do the same
with :class:`EnsembleLinear`: a layer whose weight is ``[R, in, out]``, applied by one batched matrix
product to inputs ``[R, *, in]``. Run ``r``'s output depends only on run ``r``'s weights and inputs, so
``R`` seeds train in one process as ``R`` independent networks (their gradients do not mix; with Adam,
which is invariant to the loss's ``1 / R`` scale, each run follows its own trajectory).

:func:`make_actor` builds TorchRL's ``ProbabilisticActor`` with a ``TanhNormal`` over the env's action
box, :func:`make_qvalue` a ``ValueOperator`` ``Q(s, a)``; both are what ``torchrl.objectives.SACLoss``
takes (it stacks two Q networks and maps over them with ``vmap``, which batched products support).
"""

from __future__ import annotations

import math

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn

__all__ = ["EnsembleLinear", "EnsembleMLP", "ModeEnvsActor", "fourier_frequencies", "input_boxes", "input_map",
           "make_actor", "make_qvalue", "select_run"]


class EnsembleLinear(nn.Module):
    """``y[r] = x[r] @ W[r] + b[r]`` for ``R`` independent linear layers.

    Args:
        runs: ``R``. in_features, out_features: sizes.

    Shapes: input ``[R, *, in]``, output ``[R, *, out]``. Initialised per run as ``nn.Linear``
    (uniform in ``+-1/sqrt(in)``).
    """

    def __init__(self, runs: int, in_features: int, out_features: int, generator: torch.Generator | None = None):
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(torch.empty(runs, in_features, out_features).uniform_(-bound, bound,
                                                                                        generator=generator))
        self.bias = nn.Parameter(torch.empty(runs, 1, out_features).uniform_(-bound, bound, generator=generator))

    def forward(self, x: torch.Tensor, detach: bool = False) -> torch.Tensor:
        """``detach``: with the weight and bias held fixed (gradients reach ``x`` alone)."""
        w, b = (self.weight.detach(), self.bias.detach()) if detach else (self.weight, self.bias)
        R = w.shape[0]
        lead = x.shape[1:-1]
        y = torch.baddbmm(b, x.reshape(R, -1, x.shape[-1]), w)
        return y.reshape(R, *lead, y.shape[-1])


class EnsembleMLP(nn.Module):
    """``R`` independent MLPs (ReLU hidden layers, linear output) over inputs ``[R, *, in]``.

    Several inputs are concatenated on the last dim (``Q(s, a)`` takes ``(observation, action)``).
    ``in_centre`` and ``in_scale`` (``[in]``, optional) map the input's box to ``[-1, 1]`` first,
    ``(x - centre) / scale`` (``sac.normalise``): positions in metres span the room (-0.5 to 5.5 m on the 6x6
    world) where the heading's cosine and sine span 2, and the angular rate 6 rad/s where the speed spans 1.5 m/s.
    They are buffers ``[R, 1, in]``, fixed, saved with the weights.

    ``in_freq`` (``[in, F]``, optional, with the box only; ``sac.fourier``) appends a Fourier basis of the mapped
    input ``z``: ``sin(z @ B)`` and ``cos(z @ B)``, ``2 F`` more inputs to the first layer (Konidaris, Osentoski and
    Thomas 2011, "Value Function Approximation in Reinforcement Learning Using the Fourier Basis"; Tancik et al.
    2020 on an MLP's spectral bias). :func:`input_boxes` puts axis frequencies ``pi k`` on the position up to the
    grid's cell size, so the networks can draw a 0.2 m exit cell that the raw ``(x, y)`` barely moves. A buffer
    ``[R, in, F]``, saved with the weights.

    ``cells = (origin, gridsize, (nx, ny))`` (optional; ``sac.cell_embedding``) adds a learned vector per grid cell
    to the first layer's pre-activation, ``E[r, cell(x, y)]`` with the cell of the input's (raw) position as the
    env computes it: one tiling aligned with the grid (tile coding, Sutton and Barto 2018, section 9.5.4), so a
    cost or reward that is constant on each cell is one row away. ``E`` starts at zero (the plain MLP); the grid
    is kept in buffers.
    """

    def __init__(self, runs: int, in_features: int, out_features: int, hidden: int = 128, depth: int = 2,
                 generator: torch.Generator | None = None, in_centre: torch.Tensor | None = None,
                 in_scale: torch.Tensor | None = None, in_freq: torch.Tensor | None = None,
                 cells: tuple | None = None):
        super().__init__()
        if in_freq is not None and in_centre is None:
            raise ValueError("EnsembleMLP: in_freq (a Fourier basis of the mapped input) needs the input box "
                             "in_centre, in_scale")
        n_freq = 0 if in_freq is None else int(in_freq.shape[-1])
        sizes = [in_features + 2 * n_freq] + [hidden] * depth + [out_features]
        self.layers = nn.ModuleList(EnsembleLinear(runs, a, b, generator) for a, b in zip(sizes[:-1], sizes[1:]))
        self.normalised = in_centre is not None
        self.fourier = n_freq > 0
        if self.fourier:
            freq = torch.as_tensor(in_freq, dtype=torch.float32)
            if freq.shape != (in_features, n_freq):
                raise ValueError(f"EnsembleMLP: in_freq must be [{in_features}, F], got {tuple(freq.shape)}")
            self.register_buffer("in_freq", freq.expand(runs, in_features, n_freq).clone())
        self.embedded = cells is not None
        if self.embedded:
            origin, gridsize, (nx, ny) = cells
            grid = torch.tensor([*torch.as_tensor(origin, dtype=torch.float64).reshape(2).tolist(), float(gridsize),
                                 float(nx), float(ny)], dtype=torch.float64)
            self.register_buffer("cell_grid", grid.expand(runs, 5).clone())        # origin x, y, size, nx, ny
            self._grid_shape = (int(nx), int(ny))                                  # the same, as ints (no sync)
            self.cell_embed = nn.Parameter(torch.zeros(runs, int(nx) * int(ny), sizes[1]))
        if self.normalised:
            scale = torch.ones(in_features) if in_scale is None else torch.as_tensor(in_scale, dtype=torch.float32)
            if scale.shape != (in_features,) or not bool((scale > 0).all()):
                raise ValueError(f"EnsembleMLP: in_scale must be {in_features} positive numbers, got {scale}")
            centre = torch.as_tensor(in_centre, dtype=torch.float32).reshape(in_features)
            self.register_buffer("in_centre", centre.expand(runs, 1, in_features).clone())
            self.register_buffer("in_scale", scale.expand(runs, 1, in_features).clone())

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        return self._run(xs, False)

    def forward_detached(self, *xs: torch.Tensor) -> torch.Tensor:
        """The same output with the weights held fixed: gradients reach the inputs, not the parameters (SAC's
        actor term through the critics)."""
        return self._run(xs, True)

    def cell_of(self, xy: torch.Tensor) -> torch.Tensor:
        """``[R, *, 2]`` metres -> ``[R, *]`` cell index, as :meth:`UnicycleGeometry.cell_index` (float64, clamped)."""
        g, (nx, ny) = self.cell_grid[0], self._grid_shape
        ij = torch.floor((xy.to(torch.float64) - g[:2]) / g[2] + 0.5).long()
        return ij[..., 0].clamp(0, nx - 1) * ny + ij[..., 1].clamp(0, ny - 1)

    def _run(self, xs, detach: bool) -> torch.Tensor:
        x = torch.cat(xs, -1) if len(xs) > 1 else xs[0]
        emb = None
        if self.embedded:
            lead = x.shape
            cell = self.cell_of(x[..., :2]).reshape(lead[0], -1)                        # [R, n]
            table = self.cell_embed.detach() if detach else self.cell_embed
            emb = torch.gather(table, 1, cell.unsqueeze(-1).expand(-1, -1, table.shape[-1]))
            emb = emb.reshape(*lead[:-1], table.shape[-1])
        if self.normalised:
            lead = x.shape
            z = (x.reshape(lead[0], -1, lead[-1]) - self.in_centre) / self.in_scale
            if self.fourier:
                zb = torch.bmm(z, self.in_freq)
                z = torch.cat([z, torch.sin(zb), torch.cos(zb)], -1)
            x = z.reshape(*lead[:-1], z.shape[-1])
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x, detach)
            if i == 0 and emb is not None:
                x = x + emb
            if i < last:
                x = torch.relu(x)
        return x


def make_actor(runs: int, obs_dim: int, action_low: torch.Tensor, action_high: torch.Tensor, hidden: int = 128,
               depth: int = 2, generator: torch.Generator | None = None, obs_box: tuple | None = None):
    """SAC's squashed-Gaussian actor ``a = tanh(u)`` rescaled to ``[low, high]``, ``u ~ N(mu(s), sigma(s))``.

    Returns a ``ProbabilisticActor`` reading ``"observation"`` ``[R, *, obs_dim]`` and writing ``"action"``
    (and ``"action_log_prob"``); its mode (``ExplorationType.DETERMINISTIC``) is the deterministic policy.
    ``obs_box = (centre, scale)`` or ``(centre, scale, freq)`` normalises the observation first (:class:`EnsembleMLP`;
    or a dict of its input options, :func:`input_map`).
    """
    from torchrl.modules import ProbabilisticActor, TanhNormal

    act_dim = int(action_low.numel())
    net = nn.Sequential(EnsembleMLP(runs, obs_dim, 2 * act_dim, hidden, depth, generator, **input_map(obs_box)),
                        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-3))
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(module, in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal,
                              distribution_kwargs={"low": action_low.clone(), "high": action_high.clone()},
                              return_log_prob=True)


class ModeEnvsActor(TensorDictModuleBase):
    """The collector's policy when some training envs act with the actor's mode (``sac.mode_envs``).

    Runs ``actor`` (a :func:`make_actor` actor, under the collector's exploration type) and, for the envs of
    ``mask[R, N]``, replaces the sampled ``"action"`` by the mode ``low + (high - low) (tanh(loc) + 1) / 2``: what
    ``ExplorationType.DETERMINISTIC`` gives, and what the robot runs. Those envs' episodes are the deployed
    policy's, whose cost the dual step on ``xi`` reads (:mod:`cirl_rl.continuous.estimator`).
    """

    def __init__(self, actor, mask: torch.Tensor, action_low: torch.Tensor, action_high: torch.Tensor):
        super().__init__()
        self.actor = actor
        self.in_keys, self.out_keys = list(actor.in_keys), list(actor.out_keys)
        self.register_buffer("mask", mask.to(torch.bool).clone())
        self.register_buffer("low", action_low.clone())
        self.register_buffer("high", action_high.clone())

    def forward(self, tensordict):
        td = self.actor(tensordict)
        mode = self.low + (self.high - self.low) * (torch.tanh(td.get("loc")) + 1.0) / 2.0
        m = self.mask.reshape(*self.mask.shape, *([1] * (mode.ndim - self.mask.ndim)))
        td.set("action", torch.where(m, mode.to(td.get("action").dtype), td.get("action")))
        return td


def make_qvalue(runs: int, obs_dim: int, act_dim: int, hidden: int = 128, depth: int = 2,
                generator: torch.Generator | None = None, in_box: tuple | None = None):
    """``Q(s, a)`` as a ``ValueOperator`` reading ``("observation", "action")``, writing ``"state_action_value"``;
    ``in_box = (centre, scale[, freq])`` of the ``obs_dim + act_dim`` inputs normalises them first (or a dict,
    :func:`input_map`)."""
    from torchrl.modules import ValueOperator

    return ValueOperator(EnsembleMLP(runs, obs_dim + act_dim, 1, hidden, depth, generator, **input_map(in_box)),
                         in_keys=["observation", "action"])


def input_map(box) -> dict:
    """:class:`EnsembleMLP`'s input options from ``box``: None (raw inputs), a tuple ``(centre, scale[, freq])``
    (:func:`input_boxes`), or a dict of ``in_centre``, ``in_scale``, ``in_freq``, ``cells`` as they are."""
    if box is None:
        return {}
    if isinstance(box, dict):
        return dict(box)
    return dict(zip(("in_centre", "in_scale", "in_freq"), box))


def fourier_frequencies(cells: tuple[int, int], fourier: float) -> torch.Tensor:
    """``[2, F]`` axis frequencies of the position mapped to ``[-1, 1]`` (``sac.fourier``): ``pi k`` on ``x`` for
    ``k = 1 .. ceil(fourier * nx / 2)`` and on ``y`` likewise, ``cells = (nx, ny)`` the grid's columns and rows.
    ``fourier = 1`` reaches the grid's Nyquist frequency (a period of two cells), the finest pattern the cells'
    reward can draw."""
    cols = []
    for axis, n in enumerate(cells):
        for k in range(1, math.ceil(float(fourier) * int(n) / 2) + 1):
            col = torch.zeros(2)
            col[axis] = math.pi * k
            cols.append(col)
    return torch.stack(cols, dim=1) if cols else torch.zeros(2, 0)


def input_boxes(lo: torch.Tensor, hi: torch.Tensor, action_low: torch.Tensor, action_high: torch.Tensor,
                cells: tuple[int, int] | None = None, fourier: float = 0.0):
    """``(centre, scale)`` of the observation ``(x, y, cos, sin)`` in the room ``[lo, hi]`` and of
    ``(observation, action)``: the boxes :class:`EnsembleMLP` maps to ``[-1, 1]``. ``fourier > 0`` (with the
    grid's ``cells = (nx, ny)``) adds each box's frequencies on the position, ``(centre, scale, freq)``
    (:func:`fourier_frequencies`)."""
    lo, hi = lo.to(torch.float32).reshape(2), hi.to(torch.float32).reshape(2)
    obs = (torch.cat([(lo + hi) / 2, torch.zeros(2)]), torch.cat([(hi - lo) / 2, torch.ones(2)]))
    a_lo, a_hi = action_low.to(torch.float32), action_high.to(torch.float32)
    both = (torch.cat([obs[0], (a_lo + a_hi) / 2]), torch.cat([obs[1], (a_hi - a_lo) / 2]))
    if fourier > 0:
        if cells is None:
            raise ValueError("input_boxes: fourier > 0 needs the grid's cells (nx, ny)")
        f = fourier_frequencies(cells, fourier)
        pad = torch.zeros(2, f.shape[1])
        obs = (*obs, torch.cat([f, pad]))
        both = (*both, torch.cat([f, pad, torch.zeros(int(a_lo.numel()), f.shape[1])]))
    return obs, both


def select_run(state_dict: dict[str, torch.Tensor], run: int) -> dict[str, torch.Tensor]:
    """One run's weights of an ensemble ``state_dict`` (every ``EnsembleLinear`` tensor is ``[R, ...]``),
    as the state of an ``R = 1`` network."""
    return {k: v[run:run + 1].clone() for k, v in state_dict.items()}
