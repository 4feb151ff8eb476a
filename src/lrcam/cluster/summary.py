"""The summary of a sweep: per run its state, best validation iteration and the validation
success there per team size and scene (``val_success_N``, ``val_success_crossing``),
agent-steps and wall time; across the finished runs the spread of those successes. Written as
``DIR/summary.json``, ``DIR/summary.md`` and ``DIR/validation_curves.png``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lrcam.cluster.sweep import RunSpec, run_folder, run_state
from lrcam.io import atomic_write_json, atomic_write_text, read_jsonl

PREFIX = "val_success_"


def run_summary(out: Path, spec: RunSpec, error: str | None) -> dict[str, Any]:
    """One run's row (``error``: its trial's failure in this sweep, if any)."""
    folder = run_folder(out, spec)
    metrics = folder / "metrics.jsonl"
    rows = read_jsonl(metrics, "metrics file", ("iteration",)) if metrics.exists() else []
    vals = [r for r in rows if "val_score" in r]
    best = max(vals, key=lambda r: r["val_score"]) if vals else None
    return {
        "name": spec.name, "seed": spec.seed, "varied": dict(spec.varied),
        "state": "failed" if error else run_state(folder, spec.config), "error": error,
        "iteration": rows[-1]["iteration"] if rows else 0,
        "iterations": spec.config.iterations,
        "best_iteration": best["iteration"] if best else None,
        "best_val_score": best["val_score"] if best else None,
        "best_val_success": {k[len(PREFIX):]: v for k, v in (best or {}).items()
                             if k.startswith(PREFIX)},
        "agent_steps": rows[-1].get("agent_steps", 0) if rows else 0,
        "wall_s": rows[-1].get("wall_s", 0.0) if rows else 0.0,
    }


def spread(runs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Across the finished runs, per validation cell: min, max, mean and std of the success at
    each run's best iteration."""
    done = [r for r in runs if r["state"] == "finished"]
    cells = sorted({k for r in done for k in r["best_val_success"]}, key=_order)
    out = {}
    for k in cells:
        v = np.array([r["best_val_success"][k] for r in done if k in r["best_val_success"]])
        out[k] = {"min": float(v.min()), "max": float(v.max()), "mean": float(v.mean()),
                  "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "runs": int(len(v))}
    return out


def _order(cell: str) -> tuple[int, str]:
    return (int(cell), "") if cell.isdigit() else (10**6, cell)


def markdown(runs: list[dict[str, Any]], across: dict[str, dict[str, float]], command: str
             ) -> str:
    cells = sorted({k for r in runs for k in r["best_val_success"]}, key=_order)
    heads = [f"N = {c}" if c.isdigit() else c for c in cells]
    lines = ["# Sweep summary", "", f"`{command}`", "",
             "Validation success at each run's best iteration (difficult scene per team size N, "
             "the two-robot crossing, random squares and mixed teams where trained).", "",
             "| " + " | ".join(["run", "state", "best it", *heads, "agent-steps", "wall [min]"])
             + " |",
             "|---|---|---|" + "---|" * len(cells) + "---|---|"]
    for r in runs:
        state = r["state"] if not r["error"] else f"failed: {r['error']}"
        if r["state"] == "unfinished":
            state += f" ({r['iteration']}/{r['iterations']})"
        vals = [f"{r['best_val_success'][c]:.3f}" if c in r["best_val_success"] else "-"
                for c in cells]
        lines.append("| " + " | ".join([r["name"], state, str(r["best_iteration"] or "-"), *vals,
                                        f"{r['agent_steps']:,}", f"{r['wall_s'] / 60:.1f}"])
                     + " |")
    if across:
        lines += ["", "Across the finished runs (min .. max, mean ± std):", ""]
        for c, s in across.items():
            label = f"N = {c}" if c.isdigit() else c
            lines.append(f"- {label}: {s['min']:.3f} .. {s['max']:.3f}, "
                         f"{s['mean']:.3f} ± {s['std']:.3f} ({s['runs']} runs)")
    return "\n".join(lines) + "\n"


def write_summary(out: Path, specs: list[RunSpec], errors: dict[str, str], command: str
                  ) -> list[dict[str, Any]]:
    """summary.json, summary.md and validation_curves.png in ``out``; returns the runs' rows."""
    from lrcam.plotting import plot_sweep

    runs = [run_summary(out, s, errors.get(s.name)) for s in specs]
    across = spread(runs)
    atomic_write_json(out / "summary.json", {"command": command, "runs": runs,
                                              "across_runs": across})
    atomic_write_text(out / "summary.md", markdown(runs, across, command))
    curves = {}
    for s in specs:
        metrics = run_folder(out, s) / "metrics.jsonl"
        if metrics.exists():
            curves[s.name] = read_jsonl(metrics, "metrics file", ("iteration",))
    plot_sweep(curves, out / "validation_curves.png")
    return runs
