"""Figures: what is drawn (hatches, exits, arrows), inputs (numpy/torch, [S]/[S, A]), atomic PNGs."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib
import numpy as np
import pytest
import torch
from matplotlib.figure import Figure

from cirl_rl.model.cmdp import TabularCMDP
from cirl_rl.model.plotting import plot_comparison, plot_curves, plot_trajectory, plot_world, reduce_reward, save_figure
from cirl_rl.model.world import load_world, world_from_dict

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def world6():
    return load_world(ROOT / "envs" / "gridworld_6x6.json")


@pytest.fixture(scope="module")
def lab():
    return load_world(ROOT / "envs" / "lab_maze.json")


def _patches(fig, prefix):
    return [p for ax in fig.axes for p in ax.patches if (p.get_gid() or "").startswith(prefix)]


def _quiver(fig):
    qs = [c for ax in fig.axes for c in ax.collections if c.get_gid() == "policy"]
    assert len(qs) <= 1
    return qs[0] if qs else None


def _uniform(world):
    return np.full((world.n_states, world.n_actions), 1.0 / world.n_actions)


def _random_policy(world, seed=0):
    rng = np.random.default_rng(seed)
    pi = rng.dirichlet(np.full(world.n_actions, 0.3), size=world.n_states)
    pi[pi < 0.05] = 0.0
    return pi / pi.sum(1, keepdims=True)


# ----------------------------------------------------------------------------- plot_world: layers
def test_hatched_cells_and_exits_6x6(world6):
    fig = plot_world(world6, reward=TabularCMDP.from_world(world6).r, policy=_uniform(world6))
    assert isinstance(fig, Figure)
    hatched = _patches(fig, "constraint:")
    n_cells = sum(len(c) for c in world6.constraints.values())
    assert n_cells == 6 and len(hatched) == n_cells
    assert all(p.get_hatch() == "//" for p in hatched)
    assert all(np.allclose(p.get_edgecolor()[:3], matplotlib.colors.to_rgb("#d62728")) for p in hatched)
    # each hatched rectangle covers exactly its constrained cell, in metres
    corners = {(round(p.get_x() + 0.5, 6), round(p.get_y() + 0.5, 6)) for p in hatched}
    assert corners == {tuple(round(v, 6) for v in world6.cell_to_metres(*c)) for c in world6.constraints["1"]}
    exits = _patches(fig, "exit")
    assert len(exits) == len(world6.exits) == 2
    labels = [t for ax in fig.axes for t in ax.texts if t.get_gid() == "exit-label"]
    assert len(labels) == 2 and all(t.get_text() == "E" for t in labels)
    # no legend for a single constraint
    assert fig.axes[0].get_legend() is None


def test_arrow_count_and_directions(world6):
    pi = _random_policy(world6)
    thr = 0.1
    fig = plot_world(world6, policy=pi, arrow_threshold=thr)
    q = _quiver(fig)
    expected = int(((pi > thr) & ~world6.exit_mask()[:, None]).sum())
    assert q.N == expected == q.n_arrows
    # uniform policy: every non-exit state gets one arrow per action
    q = _quiver(plot_world(world6, policy=_uniform(world6)))
    assert q.N == (world6.n_states - len(world6.exits)) * world6.n_actions
    # arrows point along the action moves, lengths proportional to the probabilities
    det = np.zeros((world6.n_states, world6.n_actions))
    det[:, 1] = 0.5
    det[:, 2] = 0.5  # RIGHT (1, 0) and UP (0, 1)
    q = _quiver(plot_world(world6, policy=det, arrow_scale=0.4))
    U, V = np.asarray(q.U), np.asarray(q.V)
    assert np.allclose(np.hypot(U, V), 0.5 * 0.4 * world6.gridsize)
    dirs = {(round(float(u), 6) > 0, round(float(v), 6) > 0) for u, v in zip(U, V)}
    assert dirs == {(True, False), (False, True)}


def test_deterministic_integer_policy(world6):
    acts = np.arange(world6.n_states) % world6.n_actions
    q = _quiver(plot_world(world6, policy=acts))
    assert q.N == world6.n_states - len(world6.exits)


def test_state_and_state_action_rewards(world6):
    S, A = world6.n_states, world6.n_actions
    r_s = np.linspace(-1, 1, S)
    img_s = plot_world(world6, reward=r_s).axes[0].images[0]
    # image rows run along y, columns along x: cell (i, j) sits at row j, column i
    arr = np.asarray(img_s.get_array())
    assert arr.shape == (world6.shape[1], world6.shape[0])
    assert arr[2, 4] == pytest.approx(r_s[world6.state_index(4, 2)])
    # a state-only [S, A] reward looks like the [S] one
    img_sa = plot_world(world6, reward=np.repeat(r_s[:, None], A, 1)).axes[0].images[0]
    assert np.allclose(np.asarray(img_sa.get_array()), arr)
    r_sa = np.random.default_rng(0).normal(size=(S, A))
    v, label = reduce_reward(world6, r_sa, "mean")
    assert np.allclose(v, r_sa.mean(1)) and "mean" in label
    assert np.allclose(reduce_reward(world6, r_sa, "max")[0], r_sa.max(1))
    assert np.allclose(reduce_reward(world6, r_sa, "UP")[0], r_sa[:, world6.action_names.index("UP")])
    assert np.allclose(reduce_reward(world6, r_sa, 2)[0], r_sa[:, 2])
    fig = plot_world(world6, reward=r_sa, reward_reduce="max")
    assert np.allclose(np.asarray(fig.axes[0].images[0].get_array()).T.ravel(), r_sa.max(1))
    with pytest.raises(ValueError, match="reward_reduce"):
        reduce_reward(world6, r_sa, "median")


def test_torch_and_numpy_agree(world6):
    m = TabularCMDP.from_world(world6)
    pi = _random_policy(world6)
    f_t = plot_world(world6, reward=m.r.float().requires_grad_(), policy=torch.tensor(pi, dtype=torch.float32))
    f_n = plot_world(world6, reward=m.r.numpy(), policy=pi)
    assert np.allclose(np.asarray(f_t.axes[0].images[0].get_array()), np.asarray(f_n.axes[0].images[0].get_array()))
    assert _quiver(f_t).N == _quiver(f_n).N


def test_show_values_and_given_axes(world6):
    fig0 = Figure()
    ax = fig0.add_subplot(1, 1, 1)
    fig = plot_world(world6, reward=np.arange(world6.n_states, dtype=float), ax=ax, show_values=True, colorbar=False)
    assert fig is fig0
    values = [t for t in ax.texts if t.get_gid() == "value"]
    assert len(values) == world6.n_states


def test_no_pyplot_figures_left_behind(world6):
    import matplotlib.pyplot as plt

    before = set(plt.get_fignums())
    plot_world(world6, reward=np.zeros(world6.n_states), policy=_uniform(world6))
    plot_curves({"a": np.arange(5.0)})
    assert set(plt.get_fignums()) == before


# ----------------------------------------------------------------------------- plot_world: bad input
@pytest.mark.parametrize("shape", [(35,), (36, 3), (4, 36), (36, 4, 1)])
def test_bad_reward_shape(world6, shape):
    with pytest.raises(ValueError, match=r"reward: expected shape \[36\] .* or \[36, 4\]"):
        plot_world(world6, reward=np.zeros(shape))


@pytest.mark.parametrize("bad", [np.zeros((36, 3)), np.zeros(36), torch.zeros(4, 36)])
def test_bad_policy_shape(world6, bad):
    with pytest.raises(ValueError, match=r"policy: expected shape \[36, 4\]"):
        plot_world(world6, policy=bad)


def test_bad_values(world6):
    with pytest.raises(ValueError, match="reward: contains NaN"):
        plot_world(world6, reward=np.full(36, np.nan))
    with pytest.raises(ValueError, match="policy: probabilities"):
        plot_world(world6, policy=-_uniform(world6))
    with pytest.raises(ValueError, match=r"policy: a deterministic policy \[36\]"):
        plot_world(world6, policy=np.full(36, 7))
    with pytest.raises(ValueError, match="trajectory"):
        plot_world(world6, trajectory=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="trajectory: state indices"):
        plot_world(world6, trajectory=[0, 1, 99])
    with pytest.raises(ValueError, match="ticks"):
        plot_world(world6, ticks="feet")
    with pytest.raises(ValueError, match="world"):
        plot_world(object())


# ----------------------------------------------------------------------------- trajectories
def test_trajectory_states_and_metres(world6):
    states = [world6.state_index(0, 0), world6.state_index(1, 0), world6.state_index(1, 1)]
    fig = plot_world(world6, trajectory=states)
    ax = fig.axes[0]
    (line,) = [ln for ln in ax.lines if ln.get_gid() == "trajectory"]
    assert np.allclose(np.c_[line.get_xdata(), line.get_ydata()], world6.state_positions()[states])
    assert [ln.get_gid() for ln in ax.lines].count("trajectory-start") == 1
    assert [ln.get_gid() for ln in ax.lines].count("trajectory-end") == 1
    xy = torch.tensor([[0.1, 0.2], [2.5, 3.7], [4.0, 4.9]])
    line = plot_trajectory(ax, world6, xy)
    assert np.allclose(line.get_xdata(), xy[:, 0].numpy()) and np.allclose(line.get_ydata(), xy[:, 1].numpy())


# ----------------------------------------------------------------------------- files
def test_png_written_atomically(world6, tmp_path, monkeypatch):
    path = tmp_path / "deep" / "er" / "fig.png"
    fig = plot_world(world6, reward=np.zeros(36), policy=_uniform(world6), path=path)
    data = path.read_bytes()
    assert len(data) > 1000 and data.startswith(PNG_MAGIC)
    assert sorted(os.listdir(path.parent)) == ["fig.png"]  # no temporary file left
    assert (path.stat().st_mode & 0o777) == 0o666 & ~_umask()

    # a failing render leaves the old file untouched and no temporary file behind
    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(fig, "savefig", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        save_figure(fig, path)
    assert path.read_bytes() == data
    assert sorted(os.listdir(path.parent)) == ["fig.png"]
    with pytest.raises(ValueError, match="path"):
        save_figure(fig, tmp_path / "fig.jpeg")


def _umask():
    m = os.umask(0o022)
    os.umask(m)
    return m


# ----------------------------------------------------------------------------- the lab maze and K > 1
def test_lab_maze(lab, tmp_path):
    m = TabularCMDP.from_world(lab)
    fig = plot_world(lab, reward=m.r, policy=_uniform(lab), path=tmp_path / "lab.png")
    assert len(_patches(fig, "constraint:")) == sum(len(c) for c in lab.constraints.values()) == 140
    assert len(_patches(fig, "exit")) == len(lab.exits) == 5
    assert _quiver(fig).N == (lab.n_states - 5) * lab.n_actions
    w, h = fig.get_size_inches()
    assert h > 1.5 * w  # tall like the 16 x 31 grid
    ax = fig.axes[0]
    assert ax.get_xlim() == pytest.approx(lab.bounds[:2]) and ax.get_ylim() == pytest.approx(lab.bounds[2:])
    assert (tmp_path / "lab.png").read_bytes().startswith(PNG_MAGIC)


def test_several_constraints_get_styles_and_legend():
    w = world_from_dict({
        "gridsize": 1, "dimensions": [3, 3], "offset": [1.5, 1.5], "noise": 0.0,
        "actions": [[0, -1], [1, 0], [0, 1], [-1, 0]], "exits": [[[3, 3], [3, 3]]],
        "obstacles": {"a": [[[1, 1], [2, 1]]], "b": [[[1, 2], [1, 2]], [[2, 1], [2, 1]]]},
    })
    fig = plot_world(w, reward=np.zeros(w.n_states))
    a, b = _patches(fig, "constraint:a"), _patches(fig, "constraint:b")
    assert len(a) == len(w.constraints["a"]) and len(b) == len(w.constraints["b"])
    assert {p.get_hatch() for p in a} != {p.get_hatch() for p in b}
    leg = fig.axes[0].get_legend()
    assert leg is not None
    texts = [t.get_text() for t in leg.get_texts()]
    assert any("'a'" in t for t in texts) and any("'b'" in t for t in texts)


# ----------------------------------------------------------------------------- plot_comparison
def test_comparison_shares_the_colour_scale(world6, tmp_path):
    m = TabularCMDP.from_world(world6)
    r2 = 2 * m.r - 1
    fig = plot_comparison(world6, [dict(reward=m.r, policy=_uniform(world6), title="expert"),
                                   dict(reward=r2, policy=np.zeros(36, dtype=int), title="learned")],
                          path=tmp_path / "cmp.png", suptitle="expert vs learned")
    grid_axes = [ax for ax in fig.axes if ax.images]
    assert [ax.get_title() for ax in grid_axes] == ["expert", "learned"]
    clims = {ax.images[0].get_clim() for ax in grid_axes}
    assert clims == {(-1.0, 1.0)}
    assert len(fig.axes) == 3  # two panels and one shared colourbar
    assert (tmp_path / "cmp.png").stat().st_size > 0
    with pytest.raises(ValueError, match=r"panels\[1\]: unknown key 'polcy'"):
        plot_comparison(world6, [dict(reward=m.r), dict(polcy=_uniform(world6))])
    with pytest.raises(ValueError, match="panels"):
        plot_comparison(world6, [])
    with pytest.raises(ValueError, match=r"reward: expected shape"):
        plot_comparison(world6, [dict(reward=np.zeros(5))])


# ----------------------------------------------------------------------------- plot_curves
def test_curves(tmp_path):
    rng = np.random.default_rng(0)
    hist = {"loss": np.exp(-np.arange(50) / 10)[None] * rng.uniform(0.5, 1.5, (4, 50)),
            "gap": torch.linspace(1, 0, 50),
            "listed": [torch.tensor(float(k)) for k in range(50)]}
    fig = plot_curves(hist, steps=np.arange(50) * 10, log=["loss"], reference={"gap": 0.0},
                      path=tmp_path / "c" / "curves.png", title="training")
    axes = fig.axes
    assert [ax.get_title() for ax in axes] == ["loss", "gap", "listed"]
    assert axes[0].get_yscale() == "log" and axes[1].get_yscale() == "linear"
    bands = [c for c in axes[0].collections if c.get_gid() == "band"]
    assert len(bands) == 1  # mean ± std band for the 2-D metric
    assert not [c for c in axes[1].collections if c.get_gid() == "band"]
    (mean,) = [ln for ln in axes[0].lines if ln.get_gid() == "mean"]
    assert np.allclose(mean.get_ydata(), hist["loss"].mean(0))
    assert np.allclose(mean.get_xdata(), np.arange(50) * 10)
    assert (tmp_path / "c" / "curves.png").read_bytes().startswith(PNG_MAGIC)
    # iteration ticks are short (200k, not 200000: long labels overlapped)
    big = plot_curves({"x": np.ones(5)}, steps=np.arange(5) * 50_000)
    big.canvas.draw()
    labels = [t.get_text() for t in big.axes[0].get_xticklabels() if t.get_text()]
    assert "200k" in labels and not any(len(t) > 5 for t in labels), labels
    # NaN entries (metrics not evaluated every iteration) are skipped
    a = np.full((2, 10), np.nan)
    a[:, ::3] = 1.0
    (mean,) = [ln for ln in plot_curves({"x": a}).axes[0].lines if ln.get_gid() == "mean"]
    assert len(mean.get_xdata()) == 4


def test_curves_bad_input():
    with pytest.raises(ValueError, match="history"):
        plot_curves({})
    with pytest.raises(ValueError, match=r"history\['x'\]: expected shape \[iters\] or \[R, iters\]"):
        plot_curves({"x": np.zeros((2, 3, 4))})
    with pytest.raises(ValueError, match="steps: expected \\[5\\]"):
        plot_curves({"x": np.zeros(5)}, steps=np.arange(4))
    with pytest.raises(ValueError, match="log: names 'y'"):
        plot_curves({"x": np.zeros(5)}, log=["y"])
    with pytest.raises(ValueError, match="reference: names 'y'"):
        plot_curves({"x": np.zeros(5)}, reference={"y": 1.0})
