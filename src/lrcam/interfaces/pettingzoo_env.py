"""A PettingZoo ``ParallelEnv`` over one episode of the batched lrcam simulator.

Contract: agents ``robot_0..robot_{N-1}`` (slot i), ``agents`` = the robots still travelling
(frozen robots never are); actions ``Discrete(3)`` (0 = follow the default controller, 1 / 2 =
turn left / right at full rate); observation float32 ``[2 + 3 (N - 1)]``: the goal in the robot's
body frame, then x_ij of every other robot j in index order (:func:`lrcam.env.neighbours`; one
no longer in the arena reads ``(1e4, 0, 0)``); reward :func:`lrcam.rewards.distance_reward`;
``reset(seed=s)`` fixes the episode and the noise; ``render_mode="rgb_array"`` only.

Usage, the layout in full, the reward's cases and the reasons (frozen robots, one jitted step):
docs/interfaces.md.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from pettingzoo import ParallelEnv

from lrcam import env as lenv
from lrcam import scenarios
from lrcam.config import SimConfig
from lrcam.dynamics import relative_state
from lrcam.rewards import DEFAULT_DANGER_GAIN, distance_reward
from lrcam.scenarios.base import ABSENT_PARK_M, EpisodeSpec, ScenarioConfig

AgentID = str


def _others_index(n: int) -> np.ndarray:
    """For each robot i, the other robots' indices in increasing order [N, N-1]."""
    return np.array([[j for j in range(n) if j != i] for i in range(n)], np.int32).reshape(n, n - 1)


def observations(sim: SimConfig, spec: EpisodeSpec, state: lenv.EnvState) -> Array:
    """Every robot's observation [B, N, 2 + 3 (N-1)] (layout in the module docstring)."""
    pose = state.pose
    b, n = pose.shape[:2]
    nb = lenv.neighbours(sim, spec, state)  # row i = observer; the diagonal is dropped below
    far = jnp.array([ABSENT_PARK_M, 0.0, 0.0], nb.x.dtype)
    rel = jnp.where(nb.mask[..., None], nb.x, far)
    idx = jnp.asarray(_others_index(n))[None, :, :, None]
    rel = jnp.take_along_axis(rel, idx, axis=2)  # [B, N, N-1, 3]
    goal_pose = jnp.concatenate([spec.goal, jnp.zeros_like(spec.goal[..., :1])], axis=-1)
    goal_body = relative_state(pose, goal_pose)[..., :2]
    return jnp.concatenate([goal_body, rel.reshape(b, n, 3 * (n - 1))], axis=-1).astype(jnp.float32)


@partial(jax.jit, static_argnums=0)
def _observe(sim: SimConfig, spec: EpisodeSpec, state: lenv.EnvState) -> Array:
    return observations(sim, spec, state)


@partial(jax.jit, static_argnums=0)
def _advance(
    sim: SimConfig, spec: EpisodeSpec, state: lenv.EnvState, action: Array, danger_gain: Array
) -> tuple[lenv.EnvState, lenv.StepInfo, Array, Array]:
    """One step of every robot from discrete actions: (state, info, reward, observations)."""
    default = lenv.default_commands(sim, spec, state)
    command, overriding = lenv.commands_from_actions(sim, default, action)
    new_state, info = lenv.step(sim, spec, state, command, overriding)
    reward = distance_reward(sim, spec, state, new_state, action, info, k=danger_gain)
    return new_state, info, reward, observations(sim, spec, new_state)


class LrcamParallelEnv(ParallelEnv[AgentID, np.ndarray, int]):
    """One lrcam episode as a PettingZoo ``ParallelEnv`` (see the module docstring).

    Args:
        scenario: a scenario name (``"difficult"``, ``"moderate"``, ``"custom"``) or a
            :class:`~lrcam.scenarios.base.ScenarioConfig`.
        num_agents: robots per episode, frozen ones included (None: the scenario's default, or
            the config's). With a config it replaces the config's ``num_agents``.
        sim: simulator settings (default :class:`~lrcam.config.SimConfig()`).
        render_mode: None or ``"rgb_array"``.
        danger_gain: k of the reward's danger term.
        **scenario_options: further scenario options when ``scenario`` is a name (e.g.
            ``num_frozen=1``, ``radius=1.5``, ``path="scene.toml"`` for ``custom``).

    Raises ValueError for a bad scenario or setting (naming the value).
    """

    metadata: dict[str, Any] = {
        "name": "lrcam_v0",
        "render_modes": ["rgb_array"],
        "render_fps": round(1 / SimConfig().dt),
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | ScenarioConfig = "difficult",
        num_agents: int | None = None,
        sim: SimConfig | None = None,
        render_mode: str | None = None,
        *,
        danger_gain: float = DEFAULT_DANGER_GAIN,
        **scenario_options: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render mode {render_mode!r} is not supported (supported: None, 'rgb_array')"
            )
        if not (isinstance(danger_gain, int | float) and math.isfinite(danger_gain)):
            raise ValueError(f"danger gain must be a finite number, got {danger_gain!r}")
        self.sim = sim if sim is not None else SimConfig()
        self.render_mode = render_mode
        self.danger_gain = float(danger_gain)
        if isinstance(scenario, str):
            if num_agents is not None:
                scenario_options["num_agents"] = num_agents
            cfg = scenarios.make_config(scenario, **scenario_options)
        elif isinstance(scenario, ScenarioConfig):
            if scenario_options:
                raise ValueError(
                    f"scenario options {sorted(scenario_options)} given with a scenario config; "
                    "set them in the config"
                )
            cfg = scenario
            if num_agents is not None and num_agents != cfg.num_agents:
                cfg = dataclasses.replace(cfg, num_agents=num_agents)
        else:
            raise ValueError(f"scenario must be a name or a ScenarioConfig, got {scenario!r}")
        self.scenario_config = cfg
        # Sampling once validates the config and fixes the team size.
        probe = scenarios.sample(jax.random.key(0), cfg, self.sim, 1)
        n = probe.num_agents
        self.possible_agents: list[AgentID] = [f"robot_{i}" for i in range(n)]
        self.agents: list[AgentID] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.obs_dim = 2 + 3 * (n - 1)
        low = np.full(self.obs_dim, -np.inf, np.float32)
        high = np.full(self.obs_dim, np.inf, np.float32)
        low[4::3], high[4::3] = -np.pi, np.pi  # headings of x_ij
        self.observation_spaces = {
            a: gymnasium.spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents
        }
        self.action_spaces = {
            a: gymnasium.spaces.Discrete(lenv.NUM_ACTIONS) for a in self.possible_agents
        }
        state_dim = 5 * n
        self.state_space = gymnasium.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)
        self._rng: np.random.Generator | None = None
        self._spec: EpisodeSpec | None = None
        self._state: lenv.EnvState | None = None
        self._gain = jnp.float32(self.danger_gain)

    # ------------------------------------------------------------------------------------------
    # PettingZoo API

    def observation_space(self, agent: AgentID) -> gymnasium.spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: AgentID) -> gymnasium.spaces.Space:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[AgentID, np.ndarray], dict[AgentID, dict]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        key = jax.random.key(int(self._rng.integers(0, 2**31 - 1)))
        k_spec, k_noise = jax.random.split(key)
        spec = (options or {}).get("spec")
        if spec is None:
            spec = scenarios.sample(k_spec, self.scenario_config, self.sim, 1)
        else:
            spec = self._check_spec(spec)
        self._spec = spec
        self._state = lenv.reset(self.sim, spec, k_noise)
        status, obs = (
            x[0]
            for x in jax.device_get((self._state.status, _observe(self.sim, spec, self._state)))
        )
        self.agents = [a for a in self.possible_agents if status[self._index[a]] == lenv.TRAVELLING]
        observations = {a: obs[self._index[a]] for a in self.agents}
        infos = {a: {"status": lenv.STATUS_NAMES[lenv.TRAVELLING]} for a in self.agents}
        return observations, infos

    def step(
        self, actions: dict[AgentID, int]
    ) -> tuple[
        dict[AgentID, np.ndarray],
        dict[AgentID, float],
        dict[AgentID, bool],
        dict[AgentID, bool],
        dict[AgentID, dict],
    ]:
        if self._state is None or self._spec is None:
            raise RuntimeError("call reset() before step()")
        live = self.agents
        if not live:
            return {}, {}, {}, {}, {}
        act = np.zeros((1, len(self.possible_agents)), np.int32)
        for agent, a in actions.items():
            if agent not in self._index:
                raise ValueError(f"unknown agent {agent!r} (agents are {self.possible_agents})")
            value = int(a)
            if value != a or not 0 <= value < lenv.NUM_ACTIONS:
                raise ValueError(f"action of {agent} must be 0, 1 or 2, got {a!r}")
            act[0, self._index[agent]] = value
        self._state, info, reward, obs = _advance(
            self.sim, self._spec, self._state, jnp.asarray(act), self._gain
        )
        # Whole arrays in one transfer (indexing device arrays would cost a dispatch each).
        status, reward, obs, reached, collided, timed_out, survived = (
            x[0]
            for x in jax.device_get(
                (
                    self._state.status,
                    reward,
                    obs,
                    info.reached,
                    info.collided,
                    info.timed_out,
                    info.survived,
                )
            )
        )
        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for agent in live:
            i = self._index[agent]
            observations[agent] = obs[i]
            rewards[agent] = float(reward[i])
            terminations[agent] = bool(reached[i] or collided[i])
            truncations[agent] = bool(timed_out[i] or survived[i])  # the time limit
            infos[agent] = {"status": lenv.STATUS_NAMES[int(status[i])]}
        self.agents = [a for a in live if status[self._index[a]] == lenv.TRAVELLING]
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global state: true poses (x, y, theta) of robots 0..N-1, then their goals (x, y)."""
        if self._state is None or self._spec is None:
            raise RuntimeError("call reset() before state()")
        pose, goal = jax.device_get((self._state.pose[0], self._spec.goal[0]))
        return np.concatenate([np.ravel(pose), np.ravel(goal)]).astype(np.float32)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode; pass render_mode='rgb_array'")
            return None
        if self._state is None or self._spec is None:
            raise RuntimeError("call reset() before render()")
        return _draw(self.sim, self._spec, self._state)

    def close(self) -> None:
        pass

    # ------------------------------------------------------------------------------------------
    # lrcam extras

    @property
    def episode_spec(self) -> EpisodeSpec:
        """The current episode (B = 1)."""
        if self._spec is None:
            raise RuntimeError("no episode yet: call reset()")
        return self._spec

    @property
    def sim_state(self) -> lenv.EnvState:
        """The simulator's state of the current episode (B = 1)."""
        if self._state is None:
            raise RuntimeError("no episode yet: call reset()")
        return self._state

    def _check_spec(self, spec: Any) -> EpisodeSpec:
        if not isinstance(spec, EpisodeSpec):
            raise ValueError(f"options['spec'] must be an EpisodeSpec, got {type(spec).__name__}")
        n = len(self.possible_agents)
        if spec.num_envs != 1 or spec.num_agents != n:
            raise ValueError(
                f"options['spec'] must hold 1 episode of {n} robots, got "
                f"{spec.num_envs} x {spec.num_agents}"
            )
        return spec


def _draw(sim: SimConfig, spec: EpisodeSpec, state: lenv.EnvState) -> np.ndarray:
    """The arena as an RGB array: robots as discs of radius d/2 (touching discs = collision),
    a heading tick each, goals as crosses of the same colour, collided robots outlined red."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    pose, goal, status = jax.device_get((state.pose[0], spec.goal[0], state.status[0]))
    present = status != lenv.ABSENT
    fig = Figure(figsize=(4, 4), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    colours = [f"C{i % 10}" for i in range(len(pose))]
    pts = np.concatenate([pose[present, :2], goal[present]])
    lo, hi = pts.min(0) - 0.4, pts.max(0) + 0.4
    for i in np.flatnonzero(present):
        x, y, th = pose[i]
        edge = "red" if status[i] == lenv.COLLIDED else "black"
        alpha = 0.4 if status[i] == lenv.FROZEN else 0.8
        r = sim.danger_radius / 2
        ax.add_patch(Circle((x, y), r, facecolor=colours[i], edgecolor=edge, alpha=alpha))
        ax.plot([x, x + r * np.cos(th)], [y, y + r * np.sin(th)], color="black", lw=1)
        if status[i] != lenv.FROZEN:
            ax.plot(goal[i, 0], goal[i, 1], marker="x", color=colours[i], ms=8)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    t = float(jax.device_get(state.step[0])) * sim.dt
    ax.set_title(f"t = {t:.1f} s", fontsize=9)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
