"""Projector display: the world with the policy overlay as an image, redrawn when the policy changes."""

import numpy as np
import pytest
from cirl_rl_robot import display
from cirl_rl_robot.display import ProjectorDisplay, image_message_fields, plot_rollout, render_world_image


def test_uses_the_library_plot_function_when_present():
    try:
        from cirl_rl.model.plotting import plot_world
    except ImportError:
        pytest.skip("cirl_rl.model.plotting is not in this checkout; the display uses its fallback drawing")
    assert display.plot_world is plot_world


def test_render_gives_an_rgb_image_with_the_policy_drawn(world, expert_pi):
    plain = render_world_image(world, height_px=300)
    img = render_world_image(world, policy=expert_pi, height_px=300)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.shape[0] == 300
    assert img.shape[1] < img.shape[0]  # the 3.2 m x 6.2 m maze is portrait
    assert img.std() > 10              # not blank
    assert (plain != img).any(-1).mean() > 0.01  # the arrows changed a good part of the picture


def test_projector_redraws_only_when_the_policy_changes(world, expert_pi):
    disp = ProjectorDisplay(world, title="W1", height_px=200)
    first = disp.update(policy=expert_pi)
    assert first is not None and disp.redraws == 1
    assert disp.update(policy=expert_pi.clone()) is None and disp.redraws == 1  # same numbers: no redraw
    other = expert_pi.flip(-1)
    second = disp.update(policy=other)
    assert second is not None and disp.redraws == 2 and (second != first).any()
    assert disp.update(policy=other, reward=np.arange(world.n_states, dtype=float)) is not None  # reward overlay
    assert disp.redraws == 3


def test_image_message_fields():
    rgb = np.zeros((4, 5, 3), dtype=np.uint8)
    rgb[1, 2] = (10, 20, 30)
    f = image_message_fields(rgb)
    assert (f["height"], f["width"], f["encoding"], f["is_bigendian"], f["step"]) == (4, 5, "rgb8", 0, 15)
    assert len(f["data"]) == 60 and f["data"][1 * 15 + 2 * 3: 1 * 15 + 2 * 3 + 3] == bytes([10, 20, 30])
    with pytest.raises(ValueError, match="H, W, 3"):
        image_message_fields(np.zeros((4, 5)))


def test_plot_rollout_writes_a_png(world, expert_pi, tmp_path):
    trace = np.array([world.cell_to_metres(7, j) for j in range(8, 12)])
    fig = plot_rollout(world, tmp_path / "p.png", policy=expert_pi, trace=trace, true_trace=trace + 0.01,
                       cells=[(7, j) for j in range(8, 12)], title="test")
    data = (tmp_path / "p.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert fig.axes and fig.axes[0].get_title() == "test"


def test_fallback_drawing_has_the_same_signature(world, expert_pi, tmp_path):
    fig = display._fallback_plot_world(world, policy=expert_pi, trajectory=np.array([[0.0, 0.0], [0.2, 0.0]]),
                                       title="fallback", path=tmp_path / "f.png")
    assert (tmp_path / "f.png").stat().st_size > 0 and fig.axes[0].get_title() == "fallback"
