"""Euclidean projections onto simple convex sets, batched over leading run dimensions.

These are the ``P_{B_c}`` and ``P_{[0, inf)}`` of Algorithm 1 and eq. (2.21), the ball ``||w|| <= c`` of the
reward class of eq. (2.8): the reward weights
``w[R, D]`` are projected onto a norm ball ``B_c = {w : ||w|| <= c}`` and the constraint duals
``xi[R, K]`` onto the non-negative orthant.

Every projection acts on the **last** dimension of ``x[*, D]`` and treats the leading dimensions
``*`` as independent runs. A radius is a float, or a tensor broadcastable to the batch shape
``x.shape[:-1]`` (for ``x[R, D]``: a scalar or ``[R]``), so runs can use different radii.

Configs pick a projection by name through :data:`PROJECTIONS` or :func:`project`::

    >>> import torch
    >>> project(torch.tensor([3.0, -4.0]), "l2_ball", 1.0)
    tensor([ 0.6000, -0.8000])
    >>> project(torch.tensor([[2.0, 0.5], [0.2, 0.1]]), "l1_ball", torch.tensor([1.0, 1.0]))
    tensor([[1.0000, 0.0000],
            [0.2000, 0.1000]])
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

__all__ = [
    "PROJECTIONS",
    "ProjectionError",
    "project",
    "project_l1_ball",
    "project_l1_ball_nonneg",
    "project_l2_ball",
    "project_linf_ball",
    "project_none",
    "project_numpy",
    "project_nonneg",
]

Radius = float | torch.Tensor


class ProjectionError(ValueError):
    """Bad projection name or radius. The message names the argument and the fix."""


def _radius(x: torch.Tensor, radius: Radius | None, kind: str) -> torch.Tensor:
    """The radius as a tensor ``[*, 1]`` that broadcasts against ``x[*, D]``."""
    if radius is None:
        raise ProjectionError(f"projection '{kind}' needs a radius (the c of B_c in eq. (2.21)); pass radius=...")
    if isinstance(radius, (int, float)) and not isinstance(radius, bool):  # fast path: no tensor, no sync
        if not (math.isfinite(radius) and radius >= 0):
            raise ProjectionError(f"projection '{kind}': radius must be finite and >= 0, got {radius!r}")
        return float(radius)
    r = torch.as_tensor(radius, dtype=x.dtype, device=x.device)
    if not torch.isfinite(r).all() or (r < 0).any():
        raise ProjectionError(f"projection '{kind}': radius must be finite and >= 0, got {radius!r}")
    batch = x.shape[:-1]
    try:
        shape = torch.broadcast_shapes(r.shape, batch)
    except RuntimeError:
        shape = None
    if shape is None or shape != batch:
        raise ProjectionError(
            f"projection '{kind}': radius of shape {tuple(r.shape)} does not broadcast to the batch shape "
            f"{tuple(batch)} of x{tuple(x.shape)}; give a float or one radius per run, shape {tuple(batch)}")
    return r.unsqueeze(-1)


def project_l1_ball(x: torch.Tensor, radius: Radius) -> torch.Tensor:
    """Project onto ``{y : ||y||_1 <= radius}`` by sorting (Duchi et al., 2008, Fig. 1).

    For a point outside the ball, ``y = sign(x) max(|x| - theta, 0)`` with the threshold
    ``theta = (sum_{j <= rho} u_j - radius) / rho``, ``u`` the sorted ``|x|`` (descending) and
    ``rho = max{j : u_j > (sum_{i <= j} u_i - radius) / j}``. Points inside are returned unchanged.
    ``O(D log D)`` per run.

    Args:
        x: ``[*, D]`` points, one per run.
        radius: float or tensor broadcastable to ``[*]``.

    Returns:
        ``[*, D]`` projections, same dtype as ``x``.
    """
    r = _radius(x, radius, "l1_ball")
    if isinstance(r, float) and x.device.type == "cpu" and not (x.requires_grad and torch.is_grad_enabled()):
        return torch.from_numpy(_l1_ball_numpy(x.detach().numpy(), r))  # the training hot path
    a = x.abs()
    u = torch.sort(a, dim=-1, descending=True).values
    css = u.cumsum(-1) - r                                                    # [*, D]
    j = torch.arange(1, x.shape[-1] + 1, dtype=x.dtype, device=x.device)
    rho = (((u - css / j) > 0) * j).amax(-1, keepdim=True).clamp_min(1).long()  # [*, 1]
    theta = css.gather(-1, rho - 1) / rho.to(x.dtype)
    y = torch.sign(x) * (a - theta).clamp_min(0)
    inside = a.sum(-1, keepdim=True) <= r
    return torch.where(inside, x, y)


def _l1_ball_numpy(x, r):
    """:func:`project_l1_ball` on a numpy array with a float radius (or ``[*, 1]`` in ``x``'s dtype): the same
    steps, less than half the per-op overhead of torch for ``[R, D]`` of a few hundred entries (tested equal)."""
    import numpy as np

    a = np.abs(x)
    inside = a.sum(-1, keepdims=True) <= r
    if inside.all():
        return x.copy()
    u = -np.sort(-a, axis=-1)
    css = np.cumsum(u, axis=-1)
    css -= r
    j = np.arange(1, x.shape[-1] + 1, dtype=x.dtype)
    rho = np.maximum(np.count_nonzero(u * j > css, axis=-1), 1)[..., None]   # u_j > css_j / j is monotone
    flat = css.reshape(-1, css.shape[-1])                                       # plain indexing: take_along_axis
    theta = (flat[np.arange(flat.shape[0]), rho.reshape(-1) - 1].reshape(rho.shape)  # costs 4x as much here
             / rho.astype(x.dtype))
    y = np.sign(x) * np.maximum(a - theta, 0)
    return np.where(inside, x, y).astype(x.dtype, copy=False)


def project_l2_ball(x: torch.Tensor, radius: Radius) -> torch.Tensor:
    """Project onto ``{y : ||y||_2 <= radius}``: ``y = x min(1, radius / ||x||_2)``.

    Args:
        x: ``[*, D]``. radius: float or tensor broadcastable to ``[*]``.

    Returns:
        ``[*, D]``.
    """
    r = _radius(x, radius, "l2_ball")
    n = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    return torch.where(n <= r, x, x * (r / n.clamp_min(torch.finfo(x.dtype).tiny)))


def project_linf_ball(x: torch.Tensor, radius: Radius) -> torch.Tensor:
    """Project onto the box ``{y : ||y||_inf <= radius}``: clip every coordinate to ``[-radius, radius]``.

    Args:
        x: ``[*, D]``. radius: float or tensor broadcastable to ``[*]``.

    Returns:
        ``[*, D]``.
    """
    r = _radius(x, radius, "linf_ball")
    if isinstance(r, float):
        return x.clamp(-r, r)
    return torch.minimum(torch.maximum(x, -r), r)


def project_nonneg(x: torch.Tensor, radius: Radius | None = None) -> torch.Tensor:
    """Project onto the non-negative orthant, ``P_{[0, inf)}`` of eq. (2.21) for the duals ``xi``.

    Args:
        x: ``[*, D]``. radius: ignored (accepted so every projection has one signature).

    Returns:
        ``max(x, 0)``, ``[*, D]``.
    """
    return x.clamp_min(0)


def project_l1_ball_nonneg(x: torch.Tensor, radius: Radius) -> torch.Tensor:
    """Project onto ``{y >= 0 : ||y||_1 <= radius}`` (non-negative rewards with an L1 budget).

    The projection onto this intersection is ``max(x - theta, 0)`` with the smallest ``theta >= 0``
    that meets the budget, which is the L1-ball projection of ``max(x, 0)``.

    Args:
        x: ``[*, D]``. radius: float or tensor broadcastable to ``[*]``.

    Returns:
        ``[*, D]``, non-negative.
    """
    return project_l1_ball(x.clamp_min(0), radius)


def project_none(x: torch.Tensor, radius: Radius | None = None) -> torch.Tensor:
    """The identity (unconstrained parameters); ``radius`` is ignored."""
    return x


PROJECTIONS: dict[str, Callable[[torch.Tensor, Radius | None], torch.Tensor]] = {
    "l1_ball": project_l1_ball,
    "l1_ball_nonneg": project_l1_ball_nonneg,
    "l2_ball": project_l2_ball,
    "linf_ball": project_linf_ball,
    "nonneg": project_nonneg,
    "none": project_none,
}
"""Projection by config name: ``PROJECTIONS[name](x, radius)``."""


def project(x: torch.Tensor, kind: str, radius: Radius | None = None) -> torch.Tensor:
    """Project ``x[*, D]`` with the projection named ``kind`` (a key of :data:`PROJECTIONS`).

    Args:
        x: ``[*, D]`` points; the leading dimensions are independent runs.
        kind: one of ``"l1_ball"``, ``"l2_ball"``, ``"linf_ball"``, ``"nonneg"``, ``"none"``.
        radius: the ball radius ``c`` (float or tensor broadcastable to ``[*]``); required for the
            balls, ignored by ``"nonneg"`` and ``"none"``.

    Returns:
        ``[*, D]``.

    Raises:
        ProjectionError: (a ``ValueError``) for an unknown ``kind``, naming the valid ones, or a bad radius.
    """
    try:
        fn = PROJECTIONS[kind]
    except (KeyError, TypeError):
        raise ProjectionError(f"projection.kind: unknown projection kind {kind!r}; valid kinds: {', '.join(sorted(PROJECTIONS))}") \
            from None
    return fn(x, radius)


def project_numpy(x, kind: str, radius=None):
    """:func:`project` on a numpy array ``x[*, D]`` with a float radius (or one per run, ``[*]``), for the CPU
    hot path of the
    dual steps: the L1 balls go straight to their numpy projection (no tensor round trip, no radius
    broadcast checks); the other kinds, already a single torch op, run through :func:`project`."""
    import numpy as np

    if radius is not None and np.ndim(radius) and kind in ("l1_ball", "l1_ball_nonneg"):
        r = np.asarray(radius)
        if r.shape != x.shape[:-1] or not (np.isfinite(r).all() and (r >= 0).all()):
            raise ProjectionError(f"projection '{kind}': radius of shape {r.shape} must be finite, >= 0 and one per "
                                  f"run, shape {x.shape[:-1]}")
        r = r.astype(x.dtype, copy=False)[..., None]  # [*, 1]: the float's arithmetic, run by run
        return _l1_ball_numpy(x if kind == "l1_ball" else np.maximum(x, 0), r)
    if kind == "l1_ball" and radius is not None:
        return _l1_ball_numpy(x, float(radius))
    if kind == "l1_ball_nonneg" and radius is not None:
        return _l1_ball_numpy(np.maximum(x, 0), float(radius))
    return project(torch.from_numpy(x), kind, radius).numpy()
