import json
import math

import numpy as np
import pytest

from cirl_rl.model.world import WorldError, load_world, rasterise_segment, world_from_dict

ROOT = __import__("pathlib").Path(__file__).resolve().parent.parent


def _base():
    return json.loads((ROOT / "envs" / "gridworld_6x6.json").read_text())


def test_6x6_cells_from_segments(world6):
    assert world6.shape == (6, 6)
    assert set(world6.exits) == {(3, 5), (5, 0)}
    assert set(world6.constraints["1"]) == {(1, 1), (2, 1), (3, 1), (4, 1), (2, 3), (3, 3)}
    assert world6.b["1"] == pytest.approx(5e-3 / (1 - 0.9))  # b_units occupancy -> expected-cost units
    assert world6.gamma == 0.9 and world6.noise == 0.05 and world6.n_actions == 4


def test_6x6_nu0_uniform_on_free_cells(world6):
    nu0 = world6.nu0()
    assert np.count_nonzero(nu0) == 36 - 2 - 6
    assert nu0.sum() == pytest.approx(1.0)
    assert nu0[world6.state_index(3, 5)] == 0 and nu0[world6.state_index(2, 1)] == 0


def test_noise_rows(world6):
    P = world6.transition_matrix()
    s = world6.state_index(2, 2)
    for a, (dx, dy) in enumerate(world6.actions):
        row = P[s, a]
        intended = world6.state_index(2 + dx, 2 + dy)
        assert row[intended] == pytest.approx(0.95)
        others = [world6.state_index(2 + ex, 2 + ey) for b, (ex, ey) in enumerate(world6.actions) if b != a]
        for o in others:
            assert row[o] == pytest.approx(0.05 / 3)
        assert row.sum() == pytest.approx(1.0)
    # corner (0, 0): moves off the grid stay in place
    c = world6.state_index(0, 0)
    down = [k for k, m in enumerate(world6.actions.tolist()) if m == [0, -1]][0]
    assert P[c, down, c] == pytest.approx(0.95 + 0.05 / 3)  # DOWN fails in place, noisy LEFT too
    # exits are absorbing
    e = world6.state_index(3, 5)
    assert np.all(P[e, :, e] == 1.0)


def test_metres_cells_round_trip(lab_world):
    w = lab_world
    assert w.shape == (16, 31)
    assert w.gridsize == pytest.approx(0.2)
    for s in range(w.n_states):
        x, y = w.state_to_metres(s)
        assert w.metres_to_state(x, y) == s
        # any point inside the cell maps to it
        assert w.metres_to_state(x + 0.09, y - 0.09) == s
    assert w.metres_to_cell(5.0, 0.0) is None
    assert len(w.exits) == 5 and "walls" in w.constraints


def test_lab_exits_are_on_the_boundary(lab_world):
    for i, j in lab_world.exits:
        assert i in (0, 15) or j in (0, 30)


def test_rasterise_diagonal_marks_every_cell_crossed():
    cells = rasterise_segment(np.array([0.5, 0.5]), np.array([2.5, 1.5]), (4, 4))
    assert cells == {(0, 0), (1, 0), (1, 1), (2, 1)}
    assert rasterise_segment(np.array([0.2, 0.2]), np.array([0.2, 0.2]), (4, 4)) == {(0, 0)}


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d.update(colour="red"), "colour"),
    (lambda d: d["obstacles"]["1"].append([[1, 1], [9, 1]]), "obstacles['1'][2]"),
    (lambda d: d.update(noise=-0.1), "noise"),
    (lambda d: d["exits"].append([[2, 1], [2, 1]]), "exits[2]"),
    (lambda d: d.update(actions=[]), "actions"),
    (lambda d: d.update(gamma=1.0), "gamma"),
    (lambda d: d.update(dimensions=[5.5, 5]), "dimensions"),
    (lambda d: d["b_values"].update({"7": 0.1}), "b_values['7']"),
])
def test_malformed_world_names_the_field(mutate, field, tmp_path):
    d = _base()
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(WorldError) as e:
        load_world(p)
    msg = str(e.value)
    assert str(p) in msg and f"'{field}'" in msg


def test_missing_file_and_bad_json(tmp_path):
    with pytest.raises(WorldError, match="no such world file"):
        load_world(tmp_path / "nope.json")
    p = tmp_path / "x.json"
    p.write_text("{ not json")
    with pytest.raises(WorldError, match="not valid JSON"):
        load_world(p)


def test_thesis_settings_file_wrapper_and_fingerprint():
    d = _base()
    gamma = d.pop("gamma")
    w1 = world_from_dict({"gridworld": d, "gamma": gamma})
    w2 = world_from_dict({**d, "gamma": gamma})
    assert w1.fingerprint() == w2.fingerprint()
    w3 = world_from_dict({**d, "gamma": gamma, "noise": 0.1})
    assert w3.fingerprint() != w1.fingerprint()
    assert world_from_dict(w1.to_dict()).fingerprint() == w1.fingerprint()


def test_infer_dimensions():
    d = _base()
    d.pop("dimensions"), d.pop("offset")
    d["infer_dimensions"] = True
    w = world_from_dict(d)
    # bounding box of the segments: x in [1, 5], y in [0, 5]
    assert w.shape == (5, 6)
    assert w.cell_to_metres(0, 0) == (1.0, 0.0)
    assert math.isclose(w.bounds[0], 0.5)


def test_relative_world_paths_resolve_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert load_world("envs/gridworld_6x6.json").shape == (6, 6)
    with pytest.raises(WorldError, match="gridworld_6x6.json"):
        load_world("envs/nope.json")
