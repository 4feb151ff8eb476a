"""Safety against timing and sensing: policies evaluated along a sweep of observation delays
and one of pose noises (``lrcam curve``, docs/results/delay-curve.md).

A :class:`Point` is one simulator setting (observation delay, position and heading noise); the
delay sweep holds the noise at :class:`lrcam.config.SimConfig`'s default, the noise sweep holds
the delay at zero with the heading noise equal to the position noise (the same number, in rad).
Each (point, policy) is one :func:`lrcam.evaluation.evaluate` on the same seed, so every policy
meets the same episodes at every point. Its result is saved atomically as it finishes, in
``OUT/points/POLICY__obsD__posP__headH.json`` with everything that defines it
(:func:`point_settings`); a rerun with the same settings reuses it, so an interrupted curve
resumes. :func:`write_outputs` writes results.json, results.md and curve.png.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lrcam.config import SimConfig
from lrcam.io import atomic_write_json, atomic_write_text

# The sweeps' names and the x axis of each: (key, axis label).
SWEEPS = (("obs_delay", "observation delay [s]"),
          ("pos_noise", "pose noise: position [m], heading [rad]"))
# The two panels of each sweep: (metric, axis label).
PANELS = (("collision_rate", "collision rate (per robot)"),
          ("success_rate", "success rate (per robot)"))


@dataclass(frozen=True)
class Point:
    """One setting of the curve: a sweep's name (a key of :data:`SWEEPS`), its x value, and the
    simulator's observation delay [s] and position [m] and heading [rad] noise std."""

    sweep: str
    x: float
    obs_delay: float
    pos_noise: float
    heading_noise: float

    def sim(self, base: SimConfig) -> SimConfig:
        """``base`` with this point's delay and noise."""
        return dataclasses.replace(base, obs_delay=self.obs_delay, pos_noise=self.pos_noise,
                                   heading_noise=self.heading_noise)

    def stem(self, policy: str) -> str:
        """The file name (no suffix) of this point's result for ``policy``."""
        return (f"{policy}__obs{self.obs_delay:g}__pos{self.pos_noise:g}"
                f"__head{self.heading_noise:g}")


def points(base: SimConfig, obs_delays: list[float], pos_noises: list[float]) -> list[Point]:
    """The delay sweep at ``base``'s noise, then the noise sweep at zero delay (heading noise =
    position noise). A bad value is one ValueError line (SimConfig's own checks)."""
    out = [Point("obs_delay", d, d, base.pos_noise, base.heading_noise) for d in obs_delays]
    out += [Point("pos_noise", n, 0.0, n, n) for n in pos_noises]
    for p in out:
        p.sim(base)  # checks: a whole number of periods, within bounds, not negative
    return out


def point_settings(policy: str, options: dict[str, Any], scenario: str, scenario_cfg: Any,
                   sim: SimConfig, trials: int, repeats: int, seed: int) -> dict[str, Any]:
    """Everything that defines a point's result, as JSON values: a saved result is reused only
    when its settings equal these."""
    settings = {"policy": policy, "policy_options": dict(sorted(options.items())),
                "scenario": scenario, "scenario_options": vars(scenario_cfg),
                "sim": sim.timing_record(), "trials": trials, "repeats": repeats, "seed": seed}
    return dict(json.loads(json.dumps(settings, default=str)))


def read_point(path: Path, settings: dict[str, Any]) -> dict[str, Any] | None:
    """The record saved at ``path`` under ``settings``; None if none is (or it is damaged, or
    ran under other settings)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(record, dict) or record.get("settings") != settings:
        return None
    return record


@dataclass(frozen=True)
class Curve:
    """What one curve runs: policies (name -> options), the scene, the base simulator (robot,
    command delay) and the episodes per point."""

    policies: dict[str, dict[str, Any]]
    scenario: str
    scenario_cfg: Any
    base: SimConfig
    trials: int
    repeats: int
    seed: int


def run_curve(out: Path, curve: Curve, pts: list[Point],
              done: Callable[[dict[str, Any], bool], None] | None = None
              ) -> list[dict[str, Any]]:
    """Run (or reuse) every (point, policy) in ``out/points``; ``done(record, reused)`` after
    each. Returns the records in order (points, then policies). A point shared by both sweeps
    (the same simulator setting) runs once."""
    from lrcam.evaluation import evaluate
    from lrcam.policies import make_policy

    records = []
    for point in pts:
        sim = point.sim(curve.base)
        for name, options in curve.policies.items():
            settings = point_settings(name, options, curve.scenario, curve.scenario_cfg, sim,
                                      curve.trials, curve.repeats, curve.seed)
            path = out / "points" / f"{point.stem(name)}.json"
            record = read_point(path, settings)
            reused = record is not None
            if record is None:
                t0 = time.perf_counter()
                result = evaluate(make_policy(name, sim, **options), curve.scenario,
                                  curve.scenario_cfg, sim, trials=curve.trials,
                                  repeats=curve.repeats, seed=curve.seed, progress=False)
                record = {"settings": settings, "result": result.as_dict(),
                          "wall_s": round(time.perf_counter() - t0, 1)}
                atomic_write_json(path, record)
            records.append({"policy": name, "sweep": point.sweep, "x": point.x,
                            **{k: record["settings"]["sim"][k] for k in
                               ("obs_delay", "pos_noise", "heading_noise")},
                            "result": record["result"], "wall_s": record.get("wall_s")})
            if done is not None:
                done(records[-1], reused)
    return records


def _stat(record: dict[str, Any], metric: str) -> tuple[float, float]:
    """(mean, std) of ``metric`` in a record (NaN where undefined, std 0 for one repeat)."""
    s = record["result"].get(metric) or {}
    mean, std = s.get("mean"), s.get("std")
    return (math.nan if mean is None else float(mean), 0.0 if std is None else float(std))


def series(records: list[dict[str, Any]], sweep: str, policy: str, metric: str
           ) -> tuple[list[float], list[float], list[float]]:
    """(x, mean, std) of ``metric`` along ``sweep`` for ``policy``, in x order."""
    rows = sorted((r for r in records if r["sweep"] == sweep and r["policy"] == policy),
                  key=lambda r: r["x"])
    stats = [_stat(r, metric) for r in rows]
    return [r["x"] for r in rows], [m for m, _ in stats], [s for _, s in stats]


def markdown(records: list[dict[str, Any]], policies: list[str], title: str) -> str:
    """results.md: per sweep, one table per metric (a line per x value, a column per
    policy, mean ± std over repeats)."""
    parts = [f"# {title}\n\nmean ± std over repeats (no ± for one repeat); rates per robot. "
             "Delay sweep at the default noise (0.01 m, 0.01 rad); noise sweep at zero delay, "
             "heading noise [rad] = position noise [m].\n"]
    for sweep, axis in SWEEPS:
        if not any(r["sweep"] == sweep for r in records):
            continue
        for metric, label in PANELS:
            lines = [f"## {label} against {axis}\n", f"| {axis} | " + " | ".join(policies)
                     + " |", "|---|" + "---|" * len(policies)]
            xs = sorted({r["x"] for r in records if r["sweep"] == sweep})
            for x in xs:
                cells = []
                for p in policies:
                    found = [r for r in records
                             if r["sweep"] == sweep and r["policy"] == p and r["x"] == x]
                    m, s = _stat(found[0], metric) if found else (math.nan, 0.0)
                    cells.append("…" if not found else "-" if math.isnan(m)
                                 else f"{m:.3f}" + (f" ± {s:.3f}" if s else ""))
                lines.append(f"| {x:g} | " + " | ".join(cells) + " |")
            parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)


def plot(records: list[dict[str, Any]], policies: list[str], path: Path, title: str) -> None:
    """curve.png: a line of two panels per sweep (collision rate, success rate against its x),
    one line per policy with its std over repeats as error bars; the legend to the right of
    the panels, off every line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lrcam.drawing import colours
    from lrcam.io import atomic_write

    sweeps = [(k, a) for k, a in SWEEPS if any(r["sweep"] == k for r in records)]
    fig, axes = plt.subplots(len(sweeps), len(PANELS), figsize=(10.5, 3.6 * len(sweeps)),
                             dpi=110, squeeze=False)
    cols = colours(len(policies))
    markers = "osD^vP*X"
    for i, (sweep, axis) in enumerate(sweeps):
        for j, (metric, label) in enumerate(PANELS):
            ax = axes[i][j]
            for k, p in enumerate(policies):
                x, m, s = series(records, sweep, p, metric)
                ax.errorbar(x, m, yerr=s if any(s) else None, color=cols[k], label=p,
                            marker=markers[k % len(markers)], ms=4, lw=1.4, capsize=2)
            ax.set_xlabel(axis)
            ax.set_ylabel(label)
            ax.set_ylim(-0.03, 1.03)
            ax.grid(alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(0.865, 0.5), frameon=False,
               title="policy", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0.0, 0.0, 0.86, 0.97))
    atomic_write(path, lambda f: fig.savefig(f, format="png"))
    plt.close(fig)


def write_outputs(out: Path, records: list[dict[str, Any]], curve: Curve, title: str,
                  command: str, wall_s: float | None) -> None:
    """results.json (the settings, the command, every point's record), results.md and
    curve.png into ``out``."""
    policies = list(curve.policies)
    data = {"command": command, "title": title, "policies": policies,
            "policy_options": curve.policies, "scenario": curve.scenario,
            "scenario_options": json.loads(json.dumps(vars(curve.scenario_cfg), default=str)),
            "base_sim": curve.base.timing_record(), "trials": curve.trials,
            "repeats": curve.repeats, "seed": curve.seed, "wall_time_s": wall_s,
            "points": records}
    atomic_write_json(out / "results.json", data)
    text = markdown(records, policies, title) + f"\nCommand: `{command}`\n"
    atomic_write_text(out / "results.md", text)
    plot(records, policies, out / "curve.png", title)
