"""The benchmarks run: a tiny setting of bench_gda_demos, bench_sgda and bench_qcirl (the others are timed
loops of the same code paths the unit tests cover)."""

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_bench_gda_demos_prints_rows_and_draws(tmp_path, capsys):
    fig = tmp_path / "demos.png"
    _load("bench_gda_demos").main(["--demos", "100", "400", "--iters", "2000", "--runs", "2", "--fig", str(fig)])
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.strip().split(" ")[0] in ("100", "400")]
    assert [r[0] for r in rows] == ["100", "400"], out
    for r in rows:
        rd20, rdmin, rdend = float(r[1]), float(r[2]), float(r[4])
        assert 0 < rdmin <= min(rd20, rdend) + 1e-9  # the minimum along training is a minimum
    assert fig.exists() and fig.stat().st_size > 10_000


def test_bench_sgda_prints_every_row(capsys):
    _load("bench_sgda").main(["--iters", "10", "--repeats", "1", "--worlds", str(ROOT / "envs" / "gridworld_6x6.json")])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith(("SGDA-CIRL", "GDA-CIRL"))]
    assert len(rows) == 5, out  # R = 1 and 10, B.1 and default; GDA R = 10
    for line in rows:
        ms = float(line.split("ours")[1].split()[0])
        assert 0 < ms < 50, line


def test_bench_qcirl_prints_every_row(capsys):
    _load("bench_qcirl").main(["--iters", "10", "--repeats", "1", "--project-iters", "5", "--no-figures"])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("Q-CIRL")]
    assert len(rows) == 2, out  # R = 10 and R = 1
    for line in rows:
        ms = float(line.split("ours")[1].split()[0])
        ratio = float(line.split("ms/iter x")[1].split()[0])
        assert 0 < ms < 50 and ratio > 0, line
    assert "SGDA-CIRL default config R=10" in out, out
    proj = [line for line in out.splitlines() if line.startswith("recipe")]
    assert len(proj) == 1 and float(proj[0].split("projected")[1].split()[0]) > 0, out


def test_bench_unicycle_prints_rows(capsys):
    _load("bench_unicycle").main(["--n", "1", "8", "--steps", "3", "--repeats", "2", "--device", "cpu"])
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith(("6x6", "lab"))]
    assert [(r[0], r[2]) for r in rows] == [("6x6", "1"), ("6x6", "8"), ("lab", "1"), ("lab", "8")], rows
    assert all(float(r[3]) > 0 and float(r[5]) > 0 for r in rows), rows


def test_bench_sac_overhead_prints_the_ratio(capsys):
    res = _load("bench_sac_overhead").main(["--runs", "1", "--envs", "2", "--hidden", "16", "--batch", "16",
                                            "--warmup", "20", "--demos", "4", "--iters", "5", "--blocks", "1"])
    out = capsys.readouterr().out
    assert "SAC-CIRL / plain TorchRL SAC loop" in out
    assert res["cirl_vs_plain_loop"] > 0 and set(res["median_s_per_frame"]) == {"sac_cirl", "plain_loop", "plain_trainer"}


def test_bench_sac_loss_prints_both_losses(capsys):
    res = _load("bench_sac_loss").main(["--runs", "1", "--batch", "16", "--warmup", "20", "--demos", "4",
                                        "--iters", "3", "--blocks", "1"])
    out = capsys.readouterr().out
    assert "torchrl / ensemble" in out and set(res["ms_per_iteration"]) == {"ensemble", "torchrl"}
    assert all(v > 0 for v in res["ms_per_iteration"].values())


def test_bench_seeds_reports_pass_rate_and_margin(capsys):
    """bench_seeds runs a check in a child process per seed and thread count and prints each row's pass rate."""
    code = _load("bench_seeds").main(["--checks", "iq_learn_plain", "--seeds", "3", "--threads", "1", "2"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert out.count("iq_learn_plain           seed 3 threads") == 2 and "ERROR" not in out, out
    rows = [line for line in out.splitlines() if line.startswith("  occupancy_l1")]
    assert len(rows) == 2 and all(" 2/2 " in r for r in rows), out              # both rows, both runs pass


def test_ci_runs_the_readme_test_command():
    """.ci/run must call the README's test command itself (set-up, machine check, tests), word for word."""
    readme = (ROOT / "README.md").read_text()
    cmd = next(line for line in readme.splitlines() if line.startswith("python3 -m venv") and "pytest" in line)
    assert cmd in (ROOT / ".ci" / "run").read_text().splitlines()
    assert ".ci/machine_check.py" in cmd


def test_bench_qcirl_identification_names_the_selection_that_loses_xi(capsys):
    """The known answer on the 6x6 world (exact model): of the rewards that explain the expert, the chi2 term's
    choice (least squares on mu_E) has xi ~0.19 of the expert's 0.9722, the sparse one (least L1) the expert's own
    xi and EPIC 0; with the state features the explanations leave one direction that moves xi."""
    import re

    _load("bench_qcirl_identification").main([])
    out = capsys.readouterr().out
    rows = {m.group(1).strip(): (float(m.group(2)), float(m.group(3)))
            for m in re.finditer(r"^  (.+?)\s+xi\s+([\d.]+) \(.*?EPIC to r_E ([\d.]+)$", out, re.M)}
    assert abs(rows["least squares on mu_E (IQ-Learn's chi2 term)"][0] - 0.191) < 0.01
    xi_l1, epic_l1 = rows["least L1, uniform (s, a)"]
    assert abs(xi_l1 - 0.9722) < 1e-3 and epic_l1 < 1e-3
    assert "1-dimensional set; 1 of its directions move xi" in out


def test_bench_sac_loss_times_named_config_variants(capsys):
    res = _load("bench_sac_loss").main(["--runs", "1", "--batch", "16", "--warmup", "20", "--demos", "4",
                                        "--iters", "3", "--blocks", "1", "--variant", "plain=sac.fourier=0",
                                        "--variant", "cells=sac.fourier=1 sac.cell_embedding=true"])
    out = capsys.readouterr().out
    assert "cells / plain" in out and set(res["ms_per_iteration"]) == {"plain", "cells"} and res["ratio"] > 0
    with pytest.raises(SystemExit):
        _load("bench_sac_loss").main(["--variant", "only=sac.fourier=1"])
