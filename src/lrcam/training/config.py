"""Every hyper-parameter of LR-CAM training, with its default and the reason for it.

A TOML file given to ``lrcam train --config`` may set any field (nested tables ``[model]``,
``[observation]``); unknown keys are an error, so a typo cannot silently fall back to a default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lrcam.checks import boolean, int_in, non_negative_float, number_in, positive_float
from lrcam.checks import seed as check_seed
from lrcam.config import DEFAULT_PROFILE, PROFILES, RobotProfile, SimConfig, load_profile
from lrcam.io import read_toml
from lrcam.learned.model import ModelConfig
from lrcam.learned.observation import ObservationConfig
from lrcam.policy_options import DEFAULT_GATE
from lrcam.rewards import DEFAULT_DANGER_GAIN, REWARD_KINDS

META_MODES = ("fomaml", "maml", "multitask")
TRAIN_SCENARIOS = ("difficult", "moderate", "crossing", "random",
                   "corridor", "doorway", "pillars", "clutter")  # the last four: with walls
RANDOM_CONTROLLERS = ("goal", "path", "wanderer")


@dataclass(frozen=True)
class TrainConfig:
    """Attributes (paper: Algorithm 1 and Sec. IV):

    Robot
        profile: the robot the policy is trained for: a built-in name (burger, waffle_pi) or
            a profile .toml file (:func:`lrcam.config.load_profile`; a relative path is taken
            from the working directory and kept absolute). The run simulates its speed, turn
            rate and danger radius and loads its HJ table (solved and cached on first use);
            its checkpoints record the robot, a resumed run keeps it, and deployment refuses a
            checkpoint on another robot (``lrcam train --profile``).
    Tasks
        agents: team sizes, one task per size and scenario. The paper meta-trains on 3..6;
            2 is added because a network that never met a single neighbour never learns to act
            on a one-slot sequence (the first shipped policies ignored a head-on pair).
        scenarios: scenario kinds of the tasks; ``crossing`` (two robots whose paths cross)
            makes a task for the 2-robot team only; ``corridor``, ``doorway``, ``pillars`` and
            ``clutter`` have walls (the network does not see them: the shield keeps its robot
            off them, and it learns to act where walls leave a robot fewer ways out).
        random_agents: more team sizes, for the ``random`` scene only (the circle and the
            annulus cannot hold large teams at their radii; the square grows with N).
        crossing_angle_range: the crossing angle is drawn per episode in this range [deg]
            (180 = head-on), so the pair meets at every angle, not only at one.
        radius_range: difficult-scenario radius drawn per episode [m] (paper: 1.5 to 1.7).
        max_frozen: up to this many frozen robots per episode (drawn 0..max_frozen).
        density_range: ``random`` scene: robots per m^2, drawn log-uniformly per task and
            iteration (default: the scoreboard's sparse to dense presets, 0.056 to 0.22).
        controllers: ``random`` scene: default controllers drawn per robot and episode from
            goal, path, wanderer (lrcam.scenarios.random).
        max_unfiltered: mixed teams: per task and iteration up to this many moving robots
            (drawn 0..max, at least one robot left filtered; which ones at random per episode)
            do not run the layer: they follow their default controller, do not cooperate and
            take no part in the loss.
        stop_and_stay_prob: share of episodes with stop-and-stay (the rest: finished robots leave).
        envs_per_task: episodes running side by side per task.
        steps: rollout chunk per iteration [steps]; episodes run on across chunks (a finished
            one is replaced at once) and the critic bootstraps the chunk's end. Short chunks
            mean frequent updates and little compute spent on finished robots.
    Reward (paper eq.)
        reward: "hj" (the paper's) or "distance" (its ablation).
        danger_weight: k in k * min_j R_ij. 10 makes a deep tube entry (V ~ -0.3) cost about
            as much per step as the -5 for an unneeded override.
        reward_scale: all rewards are multiplied by this (0.01 keeps +-300 from swamping the
            critic's gradients in the shared encoder).
        override_cost: reward of every step that does not follow the default, whatever is
            near (beyond the paper, which charges -5 only where every R_ij >= 1; 0 = the
            paper's reward). Without it a network can circle beside a neighbour until the time
            limit at no cost, the jam that a shielded run learned
            (docs/results/lrcam-history.md, "The collapse, and what stopped it").
        shield: train behind the HJ shield, as ``lrcam-shield`` deploys it (the shield's
            command wherever min_j V_ij <= eps, recorded as the turn it drove; validation runs
            lrcam-shield). Off in the paper's protocol.
        shield_penalty: reward of a step that ends inside the shield's region (min_j V_ij <=
            eps), so the network learns to act before the shield must. -3 is what the danger
            term charges for a tube entry of V = -0.3 (k V), the depth a late turn reaches.
        shield_actor: whether the steps the shield drove enter the actor's loss (as the turn
            the shield drove, a sample the network did not draw). false: they train only the
            critic and the encoder, since the network's choice there is never deployed and its
            PPO ratio is not an importance weight (docs/results/lrcam-history.md, "Training
            behind the shield"). true: the v1 rule.
    PPO
        gamma: discount (0.99: a horizon of ~10 s, the span of an avoidance manoeuvre).
        gae_lambda, clip, kl_beta (the paper's KL penalty), entropy, epochs, minibatches.
        lr_vae, lr_critic, lr_actor: the paper's lr_1, lr_2, lr_3 (Adam).
        lr_final_fraction, lr_decay_iterations: the learning rates decay linearly to this
            fraction of their base value over that many iterations, then stay (1 = constant).
            Kept apart from ``iterations`` so extending a run does not change its past.
        max_grad_norm: global gradient clipping.
        target_tau: Polyak rate of the target critic per gradient step.
        elbo_weight, vae_kl_weight: weight of the ELBO in the loss, and of its KL term.
        elbo_stride: the ELBO is estimated on every k-th step's frame (the decoder costs as
            much as the encoder; consecutive frames are nearly the same).
        rl_through_encoder: let the actor and critic losses shape the encoder as well as the
            ELBO (the paper's Algorithm 1 updates phi with the ELBO alone; with the policy's
            gradients the encoder learns what matters for avoidance sooner).
        heatup_iterations: iterations that train only the VAE, as in Algorithm 1.
    Meta-learning
        meta: "fomaml" (first-order MAML), "maml" (second order), or "multitask" (plain
            multi-task PPO, to measure what MAML brings).
        inner_lr: MAML's inner (adaptation) SGD step size.
    Run
        iterations, time_budget_min: stop at whichever comes first (0 = no time limit).
        eval_every, eval_trials: validation on fixed seeds (not the evaluation seeds) every
            ``eval_every`` iterations and after the last, keeping the best in best.msgpack;
            ``eval_every = 0``: no validation and no best.msgpack (a run validated elsewhere).
            ``eval_trials``: episodes per validation cell, 64 by default (issue 14: more than
            32; the shipped runs were validated at 32 and their configs pin it;
            docs/results/lrcam-history.md, "Training").
        validation_gate: the deployed policy's gate used in validation (see
            ``lrcam.policy_options.DEFAULT_GATE``), so the checkpoint kept is the best policy as
            it will run; inf validates the bare network (runs made before the gate existed).
        checkpoint_every: iterations between checkpoints (plus one at the end).
        seed: everything random derives from it.
    """

    profile: str = DEFAULT_PROFILE
    agents: tuple[int, ...] = (2, 3, 4, 5, 6)
    random_agents: tuple[int, ...] = ()
    scenarios: tuple[str, ...] = ("difficult", "moderate", "crossing")
    crossing_angle_range: tuple[float, float] = (30.0, 180.0)
    radius_range: tuple[float, float] = (1.5, 1.7)
    max_frozen: int = 1
    density_range: tuple[float, float] = (0.056, 0.22)
    controllers: tuple[str, ...] = ("goal",)
    max_unfiltered: int = 0
    stop_and_stay_prob: float = 0.8
    envs_per_task: int = 16
    steps: int = 64

    reward: str = "hj"
    danger_weight: float = DEFAULT_DANGER_GAIN
    reward_scale: float = 0.01
    override_cost: float = 0.0
    shield: bool = False
    shield_penalty: float = -3.0
    shield_actor: bool = True

    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    kl_beta: float = 0.5
    entropy: float = 0.01
    epochs: int = 4
    minibatches: int = 4
    lr_vae: float = 3e-4
    lr_critic: float = 3e-4
    lr_actor: float = 3e-4
    lr_final_fraction: float = 0.1
    lr_decay_iterations: int = 400
    max_grad_norm: float = 0.5
    target_tau: float = 0.05
    elbo_weight: float = 0.05
    vae_kl_weight: float = 0.01
    elbo_stride: int = 4
    rl_through_encoder: bool = True
    heatup_iterations: int = 5

    meta: str = "fomaml"
    inner_lr: float = 0.01

    iterations: int = 400
    time_budget_min: float = 0.0
    eval_every: int = 20
    eval_trials: int = 64
    validation_gate: float = DEFAULT_GATE
    checkpoint_every: int = 10
    seed: int = 0

    model: ModelConfig = field(default_factory=ModelConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)

    def __post_init__(self) -> None:
        self._check_profile()
        self._check_tasks()
        self._check_numbers()
        if self.envs_per_task % 2 and self.meta != "multitask":
            raise ValueError("envs_per_task must be even for MAML (support/query halves)")
        if self.envs_per_task % self.minibatches:
            raise ValueError(
                f"envs_per_task ({self.envs_per_task}) must be a multiple of minibatches "
                f"({self.minibatches})"
            )
        if not isinstance(self.model, ModelConfig) or not isinstance(self.observation,
                                                                       ObservationConfig):
            raise ValueError("model and observation must be [model] and [observation] tables")

    def _check_profile(self) -> None:
        """The profile names a built-in robot or a readable profile file (whose path is kept
        absolute, so a resumed run finds it from any folder)."""
        spec = self.profile
        if not isinstance(spec, str) or not spec.strip():
            raise ValueError(f"profile must be a built-in robot name ({', '.join(PROFILES)}) "
                             f"or a profile .toml file, got {spec!r}")
        load_profile(spec)  # one-line ValueError naming the value or the file
        if spec not in PROFILES:
            object.__setattr__(self, "profile", str(Path(spec).resolve()))

    @property
    def robot(self) -> RobotProfile:
        """The robot model of :attr:`profile` (read again from its file, if it is one)."""
        return load_profile(self.profile)

    def sim_config(self) -> SimConfig:
        """The simulator of the run: the robot's profile and its own danger radius."""
        return SimConfig(profile=self.robot)

    def _check_tasks(self) -> None:
        if (not isinstance(self.agents, tuple) or not self.agents
                or any(isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= 64
                       for n in self.agents)):
            raise ValueError(f"agents must be team sizes in [2, 64], got {self.agents!r}")
        if (not isinstance(self.random_agents, tuple)
                or any(isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= 64
                       for n in self.random_agents)):
            raise ValueError(f"random_agents must be team sizes in [2, 64], got "
                             f"{self.random_agents!r}")
        if self.random_agents and "random" not in self.scenarios:
            raise ValueError("random_agents are team sizes of the random scene: add \"random\" "
                             "to scenarios")
        if not isinstance(self.scenarios, tuple) or not self.scenarios:
            raise ValueError(f"scenarios must be a list of scenario names, got {self.scenarios!r}")
        for s in self.scenarios:
            if s not in TRAIN_SCENARIOS:
                raise ValueError(f"training scenarios are {'/'.join(TRAIN_SCENARIOS)}, got {s!r}")
        if self.scenarios == ("crossing",) and 2 not in self.agents:
            raise ValueError("the crossing scenario makes tasks for 2-robot teams only; "
                             "agents must include 2")
        for name, top in (("crossing_angle_range", 180.0), ("radius_range", 100.0)):
            pair = getattr(self, name)
            if not isinstance(pair, tuple) or len(pair) != 2:
                raise ValueError(f"{name} must be two numbers [lo, hi], got {pair!r}")
            lo = number_in(pair[0], name, 0.0, top, lo_open=True)
            if number_in(pair[1], name, 0.0, top, lo_open=True) < lo:
                raise ValueError(f"{name} must be 0 < lo <= hi <= {top:g}, got {pair!r}")
        if self.reward not in REWARD_KINDS:
            raise ValueError(f"reward must be one of {REWARD_KINDS}, got {self.reward!r}")
        if self.meta not in META_MODES:
            raise ValueError(f"meta must be one of {META_MODES}, got {self.meta!r}")
        int_in(self.max_frozen, "max_frozen", 0)
        int_in(self.max_unfiltered, "max_unfiltered", 0)
        pair = self.density_range
        if (not isinstance(pair, tuple) or len(pair) != 2
                or number_in(pair[0], "density_range", 0.0, 1.0, lo_open=True)
                > number_in(pair[1], "density_range", 0.0, 1.0, lo_open=True)):
            raise ValueError(f"density_range must be two densities 0 < lo <= hi <= 1 "
                             f"[robots/m^2], got {pair!r}")
        if (not isinstance(self.controllers, tuple) or not self.controllers
                or any(c not in RANDOM_CONTROLLERS for c in self.controllers)):
            raise ValueError(f"controllers must be a list of {'/'.join(RANDOM_CONTROLLERS)}, "
                             f"got {self.controllers!r}")
        number_in(self.stop_and_stay_prob, "stop_and_stay_prob", 0.0, 1.0)

    def _check_numbers(self) -> None:
        """Every number finite, of its type and in its range (``true`` is not a number)."""
        for name in ("envs_per_task", "steps", "epochs", "minibatches", "iterations",
                     "eval_trials", "checkpoint_every", "elbo_stride",
                     "lr_decay_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        int_in(self.heatup_iterations, "heatup_iterations", 0)
        int_in(self.eval_every, "eval_every", 0)
        check_seed(self.seed, "seed")
        for name in ("gamma", "gae_lambda", "lr_final_fraction", "target_tau"):
            number_in(getattr(self, name), name, 0.0, 1.0, lo_open=True)
        for name in ("lr_vae", "lr_critic", "lr_actor", "clip", "max_grad_norm", "reward_scale"):
            positive_float(getattr(self, name), name)
        for name in ("danger_weight", "kl_beta", "entropy", "elbo_weight", "vae_kl_weight",
                     "inner_lr", "time_budget_min"):
            non_negative_float(getattr(self, name), name)
        number_in(self.override_cost, "override_cost", -300.0, 0.0)
        boolean(self.shield, "shield")
        number_in(self.shield_penalty, "shield_penalty", -1000.0, 0.0)
        for name in ("shield_actor", "rl_through_encoder"):
            boolean(getattr(self, name), name)
        if isinstance(self.validation_gate, bool) or not (
                isinstance(self.validation_gate, int | float) and self.validation_gate > 0):
            raise ValueError(f"validation_gate must be positive (or inf), got "
                             f"{self.validation_gate!r}")

    @property
    def max_agents(self) -> int:
        return max(self.agents + self.random_agents)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# The settings a resumed run may change: how long it runs, nothing of how it learns.
EXTENDABLE = ("iterations", "time_budget_min")


def differences(a: TrainConfig, b: TrainConfig) -> list[str]:
    """The settings (other than :data:`EXTENDABLE`) in which two configs differ."""
    return [f.name for f in dataclasses.fields(a) if f.name not in EXTENDABLE
            and getattr(a, f.name) != getattr(b, f.name)]


def _build(cls: type, data: Any, where: str) -> Any:
    """``cls`` from a table of settings; every error is a ValueError that starts with ``where``
    (the file and table) and names the setting."""
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a table of settings, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise ValueError(f"{where}: unknown setting(s) {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        if k == "model":
            kwargs[k] = _build(ModelConfig, v, f"{where} [model]")
        elif k == "observation":
            kwargs[k] = _build(ObservationConfig, v, f"{where} [observation]")
        elif isinstance(v, list):
            kwargs[k] = tuple(v)
        else:
            kwargs[k] = v
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}") from None


def config_from_dict(data: dict[str, Any], where: str = "config") -> TrainConfig:
    """A TrainConfig from the settings of a file (``where`` names it in every error)."""
    return _build(TrainConfig, data, where)


def load_config(path: str | Path | None) -> TrainConfig:
    """Defaults, overridden by a TOML file if given."""
    if path is None:
        return TrainConfig()
    p = Path(path)
    return config_from_dict(read_toml(p, "config file"), p.name)
