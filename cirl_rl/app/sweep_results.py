"""The results of a sweep (:mod:`cirl_rl.app.sweep`): one row per setting from the trials' summaries (mean and
std over its seeds, best first), ``results.csv`` / ``results.md``, the figures ``sweep.png`` / ``heatmap.png``,
and the best setting as a config of scalars (``best.yaml``).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from .sweep_plan import Trial, _ov, trial_config
from .sweep_spec import METRICS, SweepSpec

__all__ = ["best_config", "write_figures", "write_tables"]


def _rows(spec: SweepSpec, trials: list[Trial], along: list[str], outer: list[str], out: Path) -> list[dict]:
    rows = []
    for t in trials:
        path = out / "trials" / t.id / "summary.json"
        if not path.exists():
            continue  # stopped early by ASHA before it wrote a summary, or failed
        s = json.loads(path.read_text())
        for g, setting in enumerate(t.along):
            sl = t.runs_of(g, spec.seeds)
            row = {**t.fixed, **setting, "trial": t.id, "runs": f"{sl.start}-{sl.stop - 1}"}
            for m in METRICS:
                x = np.asarray(s[m]["per_run"][sl], dtype=np.float64)
                row[m] = float(x.mean())
                row[m + "_std"] = float(x.std())
            rows.append(row)
    rows.sort(key=lambda r: r[spec.metric] if spec.mode == "min" else -r[spec.metric])
    return rows


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def write_tables(rows: list[dict], keys: list[str], spec: SweepSpec, out: Path, confirmed: dict | None) -> None:
    cols = keys + [c for m in METRICS for c in (m, m + "_std")] + ["trial", "runs"]
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c) for c in cols})
    shown = [spec.metric] + [m for m in METRICS[:4] if m != spec.metric]
    lines = [f"Sweep of {', '.join(keys)} on {spec.base}: {len(rows)} settings x {spec.seeds} seeds, "
             f"mean ± std over seeds, best {spec.metric} ({spec.mode}) first.", "",
             "| " + " | ".join(keys + shown + ["trial"]) + " |", "|" + "---|" * (len(keys) + len(shown) + 1)]
    for r in rows:
        cells = [_fmt(r[k]) for k in keys] + [f"{r[m]:.4g} ± {r[m + '_std']:.2g}" for m in shown]
        lines.append("| " + " | ".join(cells + [f"{r['trial']} (runs {r['runs']})"]) + " |")
    if confirmed:
        lines += ["", f"best.yaml run on its own ({spec.seeds} runs, `best/summary.json`): " + ", ".join(
            f"{m} {confirmed[m]['mean']:.4g} ± {confirmed[m]['std']:.2g}" for m in shown)]
    (out / "results.md").write_text("\n".join(lines) + "\n")


def write_figures(rows: list[dict], keys: list[str], spec: SweepSpec, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = spec.metric
    num = [k for k in keys if all(isinstance(r[k], (int, float)) and not isinstance(r[k], bool) for r in rows)]
    num = [k for k in num if k in spec.grid] + [k for k in num if k not in spec.grid]  # heat map: grid keys first
    fig, axes = plt.subplots(1, max(len(keys), 1), figsize=(4.2 * max(len(keys), 1), 3.4), squeeze=False)
    for ax, k in zip(axes[0], keys):
        vals = sorted({r[k] for r in rows}, key=lambda v: (isinstance(v, str), v))
        pos = {v: (v if k in num else i) for i, v in enumerate(vals)}
        xs = [pos[v] for v in vals]
        ax.errorbar([pos[r[k]] for r in rows], [r[m] for r in rows], yerr=[r[m + "_std"] for r in rows], fmt="o",
                    ms=3, alpha=0.45, capsize=2, label=f"settings (± std over {spec.seeds} seeds)")
        if len(rows) > len(vals):  # a grid: each value has several settings; their mean over the other keys
            ax.plot(xs, [np.mean([r[m] for r in rows if r[k] == v]) for v in vals], "k-o", ms=4,
                    label="mean over the other keys")
        if k in num and min(xs) > 0 and max(xs) / min(xs) >= 10:
            ax.set_xscale("log")
        if k not in num:
            ax.set_xticks(xs, [str(v) for v in vals], rotation=20)
        ax.set_xlabel(k)
        ax.set_ylabel(m)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "sweep.png", dpi=120)
    plt.close(fig)
    if len(num) >= 2:
        a, b = num[:2]
        va, vb = sorted({r[a] for r in rows}), sorted({r[b] for r in rows})
        if 1 < len(va) * len(vb) <= len(rows):  # a grid over them (random samples rarely share a value)
            H = np.full((len(vb), len(va)), np.nan)
            for i, y in enumerate(vb):
                for j, x in enumerate(va):
                    sel = [r[m] for r in rows if r[a] == x and r[b] == y]
                    if sel:
                        H[i, j] = np.mean(sel)
            fig, ax = plt.subplots(figsize=(1.0 + 0.9 * len(va), 0.8 + 0.7 * len(vb)))
            im = ax.imshow(H, origin="lower", cmap="viridis_r" if spec.mode == "min" else "viridis", aspect="auto")
            lo, hi = np.nanmin(H), np.nanmax(H)
            for i in range(len(vb)):
                for j in range(len(va)):
                    if np.isfinite(H[i, j]):
                        v = (H[i, j] - lo) / (hi - lo) if hi > lo else 0.5
                        light = v < 0.5 if spec.mode == "min" else v > 0.5      # yellow end of the colour map
                        ax.text(j, i, f"{H[i, j]:.3g}", ha="center", va="center", fontsize=7,
                                color="k" if light else "w")
            ax.set_xticks(range(len(va)), [_fmt(v) for v in va])
            ax.set_yticks(range(len(vb)), [_fmt(v) for v in vb])
            ax.set_xlabel(a)
            ax.set_ylabel(b)
            fig.colorbar(im, ax=ax, label=m)
            ax.set_title(f"{m}, mean over {spec.seeds} seeds" + (" and the other keys" if len(keys) > 2 else ""),
                         fontsize=8)
            fig.tight_layout()
            fig.savefig(out / "heatmap.png", dpi=120)
            plt.close(fig)


def best_config(spec: SweepSpec, row: dict, keys: list[str]) -> dict:
    """The best setting as a complete config of scalars, ``runs = seeds`` (``best.yaml``)."""
    cfg = trial_config(spec, [_ov(k, row[k]) for k in keys] + [f"runs={spec.seeds}"]).to_dict()
    cfg["output"]["dir"] = None
    cfg["config_name"] = f"{cfg.get('config_name') or 'sweep'}_best"
    return cfg
