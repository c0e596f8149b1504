"""Projections against cvxpy-computed Euclidean projections, batched, with per-run radii."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import torch

from cirl_rl.core.projections import PROJECTIONS, ProjectionError, project

BALLS = {"l1_ball": 1, "l2_ball": 2, "linf_ball": "inf"}


def cvx_project(x: np.ndarray, kind: str, radius: float) -> np.ndarray:
    y = cp.Variable(x.shape[0])
    if kind == "nonneg":
        cons = [y >= 0]
    elif kind == "none":
        cons = []
    elif kind == "l1_ball_nonneg":
        cons = [y >= 0, cp.norm(y, 1) <= radius]
    else:
        cons = [cp.norm(y, BALLS[kind] if BALLS[kind] != "inf" else "inf") <= radius]
    cp.Problem(cp.Minimize(cp.sum_squares(y - x)), cons).solve(solver=cp.CLARABEL, tol_gap_abs=1e-11,
                                                              tol_gap_rel=1e-11, tol_feas=1e-11)
    return y.value


@pytest.mark.parametrize("kind", sorted(PROJECTIONS))
def test_matches_cvxpy_on_batched_inputs(kind):
    g = torch.Generator().manual_seed(0)
    x = 2.0 * torch.randn(3, 4, 7, generator=g, dtype=torch.float64)   # [R1, R2, D]
    radius = torch.rand(3, 4, generator=g, dtype=torch.float64) + 0.1  # one radius per run
    y = project(x, kind, radius)
    assert y.shape == x.shape and y.dtype == x.dtype
    for i in range(3):
        for j in range(4):
            ref = cvx_project(x[i, j].numpy(), kind, radius[i, j].item())
            np.testing.assert_allclose(y[i, j].numpy(), ref, atol=1e-6)


@pytest.mark.parametrize("kind", ["l1_ball", "l1_ball_nonneg"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_float_radius_numpy_path_matches_cvxpy(kind, dtype):
    """A float radius on CPU takes the numpy fast path of the L1 projections (the trainer's)."""
    x = 2.0 * torch.randn(6, 9, generator=torch.Generator().manual_seed(4), dtype=dtype)
    y = project(x, kind, 1.3)
    assert y.shape == x.shape and y.dtype == dtype
    for i in range(6):
        np.testing.assert_allclose(y[i].numpy(), cvx_project(x[i].double().numpy(), kind, 1.3), atol=1e-5)


@pytest.mark.parametrize("kind", sorted(PROJECTIONS))
def test_project_numpy_matches_cvxpy(kind):
    """project_numpy (the dual steps' hot path, numpy in and out) projects every kind correctly."""
    from cirl_rl.core.projections import project_numpy

    x = 2.0 * np.random.default_rng(5).standard_normal((5, 8)).astype(np.float32)
    y = project_numpy(x.copy(), kind, 1.1)
    assert isinstance(y, np.ndarray) and y.shape == x.shape and y.dtype == x.dtype
    for i in range(5):
        np.testing.assert_allclose(y[i], cvx_project(x[i].astype(np.float64), kind, 1.1), atol=1e-5)


@pytest.mark.parametrize("kind", sorted(BALLS))
def test_float_radius_and_result_on_boundary(kind):
    x = 5.0 * torch.randn(16, 5, generator=torch.Generator().manual_seed(1))
    y = project(x, kind, 0.7)
    order = {"l1_ball": 1, "l2_ball": 2, "linf_ball": float("inf")}[kind]
    norms = torch.linalg.vector_norm(y, ord=order, dim=-1)
    torch.testing.assert_close(norms, torch.full((16,), 0.7), atol=1e-5, rtol=0)


@pytest.mark.parametrize("kind", sorted(PROJECTIONS))
def test_points_inside_are_unchanged(kind):
    x = torch.rand(8, 6, generator=torch.Generator().manual_seed(2), dtype=torch.float64)  # >= 0
    x = x / x.abs().sum(-1, keepdim=True) * 0.5                                              # ||x||_1 = 0.5
    assert torch.equal(project(x, kind, 1.0), x)


def test_batched_radius_equals_loop():
    x = torch.randn(5, 9, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    radius = torch.tensor([0.0, 0.1, 0.5, 1.0, 10.0], dtype=torch.float64)
    for kind in BALLS:
        y = project(x, kind, radius)
        for i in range(5):
            torch.testing.assert_close(y[i], project(x[i], kind, radius[i].item()))
    assert torch.equal(project(x, "l1_ball", radius)[0], torch.zeros(9, dtype=torch.float64))


def test_l1_ties_and_exact_threshold():
    x = torch.tensor([[1.0, 1.0, 1.0], [3.0, -1.0, 0.0]], dtype=torch.float64)
    y = project(x, "l1_ball", 1.5)
    torch.testing.assert_close(y, torch.tensor([[0.5, 0.5, 0.5], [1.5, 0.0, 0.0]], dtype=torch.float64))


def test_bad_kind_names_it_and_lists_valid_ones():
    with pytest.raises(ValueError) as e:
        project(torch.zeros(3), "l3_ball", 1.0)
    msg = str(e.value)
    assert "'l3_ball'" in msg
    for k in PROJECTIONS:
        assert k in msg


def test_bad_radius():
    with pytest.raises(ProjectionError, match="needs a radius"):
        project(torch.zeros(2, 3), "l2_ball")
    with pytest.raises(ProjectionError, match=">= 0"):
        project(torch.zeros(2, 3), "l1_ball", -1.0)
    with pytest.raises(ProjectionError, match="broadcast"):
        project(torch.zeros(2, 3), "linf_ball", torch.ones(3))
    project(torch.zeros(2, 3), "nonneg")  # no radius needed

