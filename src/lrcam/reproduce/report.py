"""The report of a reproduction: ``report.md`` (the claims checked, wall times, every section,
the policies used, the software and machine) and ``results.json`` (every evaluation, as
``lrcam evaluate --json`` writes it). Both are rewritten atomically after every part, so an
interrupted run leaves a report of what it finished, marked partial. Nothing here runs a policy.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import time
from importlib import metadata
from pathlib import Path
from typing import Any

from lrcam.io import atomic_write_text
from lrcam.reproduce.lab import CHECKPOINTS, Plan
from lrcam.reproduce.sections import Section

_HEADER = (
    "{trials} trials x {repeats} repeats per evaluation, seed {seed} (every "
    "policy meets the same episodes), mean ± sample std over the repeats. Every evaluation "
    "is in `results.json`. The paper's values are from its Tables I to IV; its Fig. 2 and 3 "
    "are plots without numbers, so for them the paper's claims are checked instead."
)
_METRICS = (
    "Metrics: success = robots that reached their goal without a collision / robots; "
    "restrictiveness factor = robot-steps on which LR-CAM (or a baseline) did not follow "
    "the default controller / robot-steps travelling (the paper counts 'interrupting "
    "actions over all actions')."
)


def software() -> dict[str, str]:
    """Versions of Python, the platform, the packages that made the numbers, and the git commit
    of the source checkout when lrcam runs from one."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("lrcam", "numpy", "jax", "jaxlib", "flax", "optax", "hj-reachability",
                 "highspy", "pyrvo", "matplotlib"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    data = CHECKPOINTS["paper"].parent
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=data, text=True,
                             capture_output=True, timeout=10)
        if rev.returncode == 0:
            dirty = subprocess.run(["git", "status", "--porcelain", "--", "."],
                                   cwd=data.parent, text=True, capture_output=True, timeout=10)
            out["lrcam git commit"] = rev.stdout.strip() + (" (+ local changes)"
                                                            if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def _policy_line(name: str, path: Path) -> str:
    """The policy's table row: file, hash and training iteration (read from the checkpoint's
    metadata alone, without building its network: this runs when a run is interrupted too)."""
    from lrcam.learned.checkpoint import FORMAT_TRAIN, json_field, read_state

    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    state = read_state(path)
    meta = json_field(state, "progress" if state["format"] == FORMAT_TRAIN else "info", path)
    it = meta.get("iteration", "?") if isinstance(meta, dict) else "?"
    return f"| {name} | `{path.name}` | {digest} | {it} |"


def write(out: Path, plan: Plan, results: list[dict[str, Any]], sections: list[Section],
          wall: float, command: str, sw: dict[str, str], stopped: str = "") -> None:
    """Write ``out/results.json`` and ``out/report.md`` for the ``sections`` finished so far
    (``wall``: seconds since the run began; ``sw``: :func:`software`, taken before it). A report
    of fewer parts than planned says it is partial, and why: ``stopped`` tells how the run
    ended early (e.g. "was interrupted during fig2"); without it the run is still going or
    was killed."""
    atomic_write_text(out / "results.json", json.dumps(results, indent=1) + "\n")
    lines = [
        "# LR-CAM: the paper's experiments, reproduced",
        "",
        f"Made by `{command or 'lrcam reproduce'}` on {time.strftime('%Y-%m-%d %H:%M %Z')}: "
        + _HEADER.format(trials=plan.trials, repeats=plan.repeats, seed=plan.seed),
        "",
    ]
    done = [s.key for s in sections]
    if done != list(plan.planned):
        left = [p for p in plan.planned if p not in done]
        why = (f"the run {stopped}" if stopped
               else "the run is still going, or was stopped before it could say so")
        lines += [f"**Partial report**: {len(done)} of {len(plan.planned)} parts finished "
                  f"(not yet: {', '.join(left)}); {why}.", ""]
    lines += [_METRICS, "", "## Claims checked", "", "| claim | holds | numbers |", "|---|---|---|"]
    for s in sections:
        for text, holds, numbers in s.claims:
            lines.append(f"| {text} | {'yes' if holds else '**no**'} | {numbers} |")
    lines += ["", "## Wall time", "", "| part | wall time [s] |", "|---|---|"]
    lines += [f"| {s.title} | {s.wall_s:.0f} |" for s in sections]
    lines += [f"| total | {wall:.0f} |", ""]
    for s in sections:
        lines += [f"## {s.title}", "", s.body.rstrip(), ""]
    lines += ["## Policies", "", "| role | file (lrcam/data) | sha256 | training iteration |",
              "|---|---|---|---|"]
    lines += [_policy_line(name, path) for name, path in CHECKPOINTS.items()]
    lines += ["", "## Software and machine", "", "| | |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in sw.items()]
    lines += [f"| CPU cores | {os.cpu_count()} |",
              f"| XLA_FLAGS | `{os.environ.get('XLA_FLAGS', '')}` |", ""]
    atomic_write_text(out / "report.md", "\n".join(lines))
