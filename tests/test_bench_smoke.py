"""The benchmarks run: a tiny setting of each one that has a command line."""

import importlib.util
import sys
from pathlib import Path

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
