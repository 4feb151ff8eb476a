"""Why an evaluation's robots failed: for each episode with a collision or a timeout (up to a
cap), its trajectory figure and a JSON record (``lrcam evaluate ... --failures DIR``).

An evaluation runs without recording. :class:`FailureRecorder` sees each batch once it has run
(:data:`lrcam.evaluation.BatchHook`) and runs the batches that hold failures again with
``record=True`` and the same keys, which gives the same episodes: only the failing episodes
where the batch has one noise key per episode (fixed test suites), the whole batch otherwise
(its episodes share one noise key, so a subset would see other noise). Each rerun is checked
against the first run (every robot's outcome and finish time): ``reproduced`` in the record.

Per failed robot the record gives:

- ``outcome`` (collided / timeout) and ``time_s``;
- for a collision, each ``partner`` (the robots within d of it on that step, as the simulator
  checks) and its ``type`` just before the contact: ``travelling``, ``parked`` (reached its goal
  and stayed), ``frozen``, ``collided`` (a wreck of an earlier collision), or ``not filtered``
  (travelling without the safety layer in a mixed team: the spec's ``filtered`` is False);
  where the collision was with a static obstacle of the scene (its centre within the obstacle
  radius d/2 of one: ``EpisodeStats.hit_obstacle``), a partner of ``type`` ``obstacle``
  (``robot`` null) naming the nearest feature: ``feature`` (``wall segment``, a wall piece or a
  polygon's edge, or ``pillar``), its ``index`` among the scene's segments or pillars
  (:func:`lrcam.obstacles.real`), its ``geometry`` (x0, y0, x1, y1 or x, y, r), the
  ``nearest_point`` on it and the ``distance_m`` of the robot's centre from it;
- ``min_value_last_1s``: the smallest pairwise HJ safety value min_j V_ij over the last second
  of decisions before the failure (the shipped table, on true poses; the policy saw noisy ones,
  0.01 m and 0.01 rad off), ``value_at_last_decision``, and the same against the partner;
- ``overriding_last_1s`` and ``turn_rate_last_1s`` [rad/s] of its last decisions (the turn rate
  as driven, from the recorded headings);
- for LR-CAM (a policy with a gate), ``gate``, ``gate_open_last_1s`` (min_j V_ij < gate at each
  of those decisions, over the neighbours that open the gate: parked robots only with
  ``gate_parked``, frozen ones not with ``static_obstacles``, hidden ones not with
  ``gate_sight``), ``below_gate_for_s`` (how long the value had been below the gate without a
  break) and ``first_override_s_before`` (how long before the failure it first overrode in
  that stretch; null: it never did).

``summary.json`` counts outcomes, partner types, open gates and late overrides over the records.
A run without failures writes nothing.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from lrcam import obstacles
from lrcam import reachability as hj
from lrcam.angles import wrap_angle
from lrcam.config import SimConfig
from lrcam.dynamics import relative_state
from lrcam.env import (
    COLLIDED,
    FROZEN,
    REACHED,
    STATUS_NAMES,
    TIMEOUT,
    TRAVELLING,
    EnvState,
    arena_of,
    neighbour_mask,
)
from lrcam.episodes import Trajectory
from lrcam.evaluation import EvaluatedBatch, run_policy
from lrcam.io import atomic_write_json as write_json
from lrcam.policies import Policy
from lrcam.policy_options import LrcamOptions
from lrcam.robots import one_model
from lrcam.scenarios.base import EpisodeSpec
from lrcam.shield.gate import gate_value, hidden

DEFAULT_MAX = 20
LAST_S = 1.0  # the window before a failure that a record describes [s]


def failing_episodes(state: EnvState) -> np.ndarray:
    """Episodes [B] bool in which some robot collided or timed out."""
    status = np.asarray(state.status)
    return np.any((status == COLLIDED) | (status == TIMEOUT), axis=1)


def _same_outcome(a: EnvState, rows_a: np.ndarray, b: EnvState, rows_b: np.ndarray) -> bool:
    fa, fb = np.asarray(a.stats.finish_time)[rows_a], np.asarray(b.stats.finish_time)[rows_b]
    return bool(np.array_equal(np.asarray(a.status)[rows_a], np.asarray(b.status)[rows_b])
                and np.array_equal(fa, fb, equal_nan=True))


class FailureRecorder:
    """Writes ``DIR/failure_NNN.json`` and ``.png`` for up to ``max_records`` failing episodes
    of the batches it is called with, and ``DIR/summary.json`` on :meth:`finish`."""

    def __init__(self, policy: Policy, sim: SimConfig, out: str | Path,
                 max_records: int = DEFAULT_MAX) -> None:
        if not isinstance(max_records, int) or max_records < 1:
            raise ValueError(f"the failure cap must be an integer >= 1, got {max_records!r}")
        one_model(sim, "--failures (its records hold each pair's HJ value)",
                  "lrcam evaluate without --failures")
        self.policy, self.sim, self.out, self.max_records = policy, sim, Path(out), max_records
        self.records: list[dict[str, Any]] = []
        self.failing = 0  # failing episodes seen, recorded or not
        self._table: hj.ValueTable | None = None

    def __call__(self, batch: EvaluatedBatch) -> None:
        rows = np.flatnonzero(failing_episodes(batch.state))
        self.failing += len(rows)
        rows = rows[: self.max_records - len(self.records)]
        if not len(rows):
            return
        spec, state, traj, pos = self._rerun(batch, rows)
        hit = np.asarray(state.stats.hit_obstacle)
        for row, p in zip(rows, pos, strict=True):
            reproduced = _same_outcome(batch.state, np.array([row]), state, np.array([p]))
            self._write(batch, int(row), spec, traj, int(p), reproduced, hit[p])

    def _rerun(self, batch: EvaluatedBatch, rows: np.ndarray
               ) -> tuple[EpisodeSpec, EnvState, Trajectory, np.ndarray]:
        """(spec, final state, trajectory, where ``rows`` are in them) of the recorded rerun."""
        if batch.noise_keys is not None:
            sub = jax.tree_util.tree_map(lambda a: a[rows], batch.spec)
            state, traj = run_policy(self.policy, self.sim, sub, batch.key, record=True,
                                     noise_keys=batch.noise_keys[rows])
            pos = np.arange(len(rows))
        else:
            sub = batch.spec
            state, traj = run_policy(self.policy, self.sim, sub, batch.key, record=True)
            pos = rows
        assert traj is not None
        return sub, state, traj, pos

    def _write(self, batch: EvaluatedBatch, row: int, spec: EpisodeSpec, traj: Trajectory, e: int,
               reproduced: bool, hit_obstacle: np.ndarray | None = None) -> None:
        from lrcam import plotting

        k = len(self.records)
        stem = f"failure_{k:03d}"
        label = batch.labels[row] if batch.labels is not None else {}
        record: dict[str, Any] = {
            "index": k,
            "policy": self.policy.name,
            "repeat": batch.repeat,
            "episode": row,
            **label,
            "time_limit_s": float(np.asarray(spec.time_limit)[e]),
            "reproduced": reproduced,
            "figure": f"{stem}.png",
            "failures": self._describe(spec, traj, e, hit_obstacle),
        }
        self.out.mkdir(parents=True, exist_ok=True)
        where = f"{label['file']} trial {label['trial']}" if label else f"episode {row}"
        title = f"{self.policy.name}: {where}, repeat {batch.repeat}"
        plotting.plot_trajectories(self.sim, spec, traj, self.out / f"{stem}.png", episode=e,
                                   title=title)
        write_json(self.out / f"{stem}.json", record)
        self.records.append(record)

    def _filtered(self, spec: EpisodeSpec, e: int) -> np.ndarray | None:
        """Which robots of episode e run the safety layer [N]; None when all present ones do
        (not a mixed team)."""
        flags = getattr(spec, "filtered", None)
        if flags is None:
            return None
        flags = np.asarray(flags)[e].astype(bool)
        present = np.asarray(spec.present)[e]
        return None if flags[present].all() else flags

    def _describe(self, spec: EpisodeSpec, traj: Trajectory, e: int,
                  hit_obstacle: np.ndarray | None = None) -> list[dict[str, Any]]:
        """One record per failed robot of episode e; ``hit_obstacle`` [N]: whose collision was
        with a static obstacle (the rerun's ``EpisodeStats.hit_obstacle``; None: from the
        recorded poses, as the simulator checks)."""
        sim = self.sim
        pose = np.asarray(traj.pose[:, e], np.float64)  # [T+1, N, 3]
        status = np.asarray(traj.status[:, e])  # [T+1, N]
        over = np.asarray(traj.overriding[:, e])  # [T, N]
        stay = np.asarray(spec.stop_and_stay)[e]  # a numpy bool
        final = status[-1]
        failing = [int(r) for r in np.flatnonzero((final == COLLIDED) | (final == TIMEOUT))]
        values = self._values(pose, status, stay, failing)  # [T+1, failing, N]
        filtered = self._filtered(spec, e)
        opts = self.policy.options
        gate = float(np.float32(opts.gate)) if isinstance(opts, LrcamOptions) else None
        if gate is not None:  # who opens the gate: its one home, lrcam.shield.gate
            parked = (status == REACHED) & stay
            gate_v = np.asarray(gate_value(self._in_sight(spec, e, pose, failing, values,
                                                          opts.gate_sight),
                                           np.broadcast_to(status[..., None, :],
                                                                   values.shape),
                                           np.broadcast_to(parked[..., None, :], values.shape),
                                           opts.gate_parked,
                                           opts.gate_frozen()), np.float64)
        window = max(1, round(LAST_S / sim.dt))
        out = []
        for row, i in enumerate(failing):
            k = int(np.argmax(status[:, i] == final[i]))  # pose index of the failure
            lo = max(0, k - window)
            v_i = values[:, row].min(axis=-1)  # min_j V_ij at each pose [T+1]
            heading = np.diff(pose[lo:k + 1, i, 2])
            rec: dict[str, Any] = {
                "robot": int(i),
                "outcome": STATUS_NAMES[final[i]],
                "time_s": round(k * sim.dt, 6),
                "filtered": None if filtered is None else bool(filtered[i]),
                "min_value_last_1s": _num(v_i[lo:k].min()),
                "value_at_last_decision": _num(v_i[k - 1]),
                "overriding_last_1s": [bool(x) for x in over[lo:k, i]],
                "turn_rate_last_1s": [round(float(w), 4)
                                      for w in wrap_angle(heading) / sim.dt],
            }
            if final[i] == COLLIDED:
                rec["partners"] = self._partners(pose, status, over, values[:, row], filtered, i,
                                                 k, lo)
                wall = obstacle_partner(spec, e, pose[k, i, :2], sim.obstacle_radius,
                                        None if hit_obstacle is None else bool(hit_obstacle[i]))
                if wall is not None:
                    rec["partners"].append(wall)
            else:
                rec["distance_to_goal_m"] = _num(
                    np.linalg.norm(pose[k, i, :2] - np.asarray(spec.goal[e, i], np.float64)))
            if gate is not None:
                rec.update(_gate(gate_v[:, row], over[:, i], gate, lo, k, sim.dt))
            out.append(rec)
        return out

    def _partners(self, pose: np.ndarray, status: np.ndarray, over: np.ndarray,
                  values: np.ndarray, filtered: np.ndarray | None, i: int, k: int, lo: int
                  ) -> list[dict[str, Any]]:
        """Who robot i hit on step k (the simulator's check: in the arena before the step,
        centres closer than d after it) and what they were doing; ``values`` [T+1, N]: its
        V_ij."""
        before = status[k - 1]
        arena = np.isfinite(values[k - 1])  # in the arena before the step, not i itself
        dist = np.linalg.norm(pose[k, :, :2] - pose[k, i, :2], axis=-1)
        out = []
        for j in np.flatnonzero(arena & (dist < self.sim.danger_radius)):
            kind = {TRAVELLING: "travelling", REACHED: "parked", FROZEN: "frozen",
                    COLLIDED: "collided"}.get(int(before[j]), STATUS_NAMES[before[j]])
            if kind == "travelling" and filtered is not None and not filtered[j]:
                kind = "not filtered"
            out.append({
                "robot": int(j),
                "type": kind,
                "distance_m": _num(dist[j]),
                "min_value_last_1s": _num(values[lo:k, j].min()),
                "overrode_last_1s": int(over[lo:k, j].sum()),
            })
        return out

    def _values(self, pose: np.ndarray, status: np.ndarray, stop_and_stay: np.bool_,
                rows: list[int]) -> np.ndarray:
        """V_ij [T+1, R, N] of the robots i in ``rows`` on true poses, +inf where j is not an
        obstacle in the arena for i (:func:`lrcam.env.arena_of`) and for j = i (only the rows
        asked for: a fleet's N x N over a whole episode would not fit in memory)."""
        if self._table is None:
            self._table = hj.load_table(self.sim.profile, self.sim.danger_radius)
        p32 = jnp.asarray(pose, jnp.float32)
        x = relative_state(p32[:, rows][..., :, None, :], p32[..., None, :, :])
        v = np.asarray(hj.values(self._table, x), np.float64)
        mask = neighbour_mask(arena_of(status, stop_and_stay))[:, rows]
        return np.where(mask, v, np.inf)

    @staticmethod
    def _in_sight(spec: EpisodeSpec, e: int, pose: np.ndarray, rows: list[int],
                  values: np.ndarray, sight: bool) -> np.ndarray:
        """``values`` [T+1, R, N] with +inf where, with ``gate_sight``, robot j was hidden from
        robot i of ``rows`` behind an obstacle of episode e (:func:`lrcam.shield.gate.hidden`)."""
        if not sight or not spec.obstacles.num_features or not rows:
            return values
        obs = jax.tree_util.tree_map(lambda a: a[e:e + 1], spec.obstacles)
        xy = np.asarray(pose[..., :2], np.float32)
        a = np.broadcast_to(xy[:, rows, None, :], values.shape + (2,))
        b = np.broadcast_to(xy[:, None, :, :], values.shape + (2,))
        return np.where(np.asarray(hidden(obs, a[None], b[None]))[0], np.inf, values)

    def finish(self) -> dict[str, Any] | None:
        """Write ``summary.json`` (None and nothing written when no episode failed)."""
        if not self.records:
            return None
        robots = [r for rec in self.records for r in rec["failures"]]
        partners = [p for r in robots for p in r.get("partners", [])]
        summary: dict[str, Any] = {
            "policy": self.policy.name,
            "failing_episodes": self.failing,
            "recorded": len(self.records),
            "reproduced": sum(rec["reproduced"] for rec in self.records),
            "robots": dict(Counter(r["outcome"] for r in robots)),
            "partner_types": dict(Counter(p["type"] for p in partners)),
            "overrode_in_last_1s": sum(any(r["overriding_last_1s"]) for r in robots),
        }
        gated = [r for r in robots if "gate_open_last_1s" in r]
        if gated:
            summary["gate_open_at_last_decision"] = sum(
                bool(r["gate_open_last_1s"] and r["gate_open_last_1s"][-1]) for r in gated)
            summary["never_overrode_while_below_gate"] = sum(
                r["first_override_s_before"] is None and r["below_gate_for_s"] > 0
                for r in gated)
        write_json(self.out / "summary.json", summary)
        return summary


def obstacle_partner(spec: EpisodeSpec, e: int, xy: np.ndarray, radius: float,
                     hit: bool | None = None) -> dict[str, Any] | None:
    """The ``obstacle`` partner of a robot of episode e that collided at ``xy`` (module
    docstring), or None where its collision was not with an obstacle: ``hit`` says whether
    it was (None: its centre within ``radius`` of a feature, the simulator's check)."""
    seg, circ = obstacles.real(spec.obstacles, e)
    if not len(seg) + len(circ) or hit is False:
        return None
    obs = obstacles.Obstacles(jnp.asarray(seg[None], jnp.float32),
                              jnp.asarray(circ[None], jnp.float32))
    p = jnp.asarray(np.asarray(xy, np.float32)[None, None])
    dist, nearest = (np.asarray(a, np.float64)[0, 0] for a in obstacles.nearest_points(obs, p))
    f = int(np.argmin(dist))
    if hit is None and not dist[f] < radius:
        return None
    pillar = f >= len(seg)
    geometry = circ[f - len(seg)] if pillar else seg[f]
    return {
        "robot": None,
        "type": "obstacle",
        "feature": "pillar" if pillar else "wall segment",
        "index": f - len(seg) if pillar else f,
        "geometry": [_num(v) for v in np.asarray(geometry, np.float64)],
        "nearest_point": [_num(v) for v in nearest[f]],
        "distance_m": _num(dist[f]),
    }


def _gate(v_i: np.ndarray, over_i: np.ndarray, gate: float, lo: int, k: int, dt: float
          ) -> dict[str, Any]:
    """The LR-CAM gate before a failure at pose k (see the module docstring)."""
    below = v_i[:k] < gate  # at each decision 0..k-1
    start = k
    while start > 0 and below[start - 1]:
        start -= 1
    overrides = np.flatnonzero(over_i[start:k])
    return {
        "gate": round(gate, 6),  # the float32 0.3 reads as 0.3
        "gate_open_last_1s": [bool(b) for b in below[lo:k]],
        "below_gate_for_s": round((k - start) * dt, 6),
        "first_override_s_before": (round((k - start - int(overrides[0])) * dt, 6)
                                    if overrides.size else None),
    }


def _num(x: Any) -> float | None:
    v = float(x)
    return round(v, 6) if math.isfinite(v) else None

