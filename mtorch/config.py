"""Typed configuration schemas behind every YAML in ``conf/``, and their conversion.

The Hydra entry points compose a config, call :func:`to_typed` once (inside
:func:`usage_errors`) and hand the plain dataclass to a library function that never imports Hydra.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import re
import sys
import typing
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from mtorch.envs.transport import TransportConfig

REPO_DIR = Path(__file__).resolve().parents[1]
"""The repository (the package is installed in editable mode)."""
CONF_DIR = str(REPO_DIR / "conf")
"""The repository's ``conf/``."""
REFERENCE_CHECKPOINTS = str(REPO_DIR / "outputs" / "reference" / "checkpoints")
"""The published actors, ``<method>/seed<k>.pt``."""
POLICIES = ("learned", "nearest", "one", "nearest_one", "handset", "eager_handset", "oracle")
EXPERTS = ("handset", "eager_handset")  # scripted priority actions a learned actor can imitate


@dataclass
class MethodConfig:
    """One method of SPEC §3: which policy acts, and the environment variant it acts in."""

    name: str = ""
    """The method's name, which its YAML in conf/method/ sets; checkpoints record it."""
    policy: str = "learned"
    """"learned" (an actor checkpoint) or a scripted policy: nearest, one, nearest_one, handset."""
    global_comm: bool = True
    """Robots may listen to broadcast priorities (False: Local)."""
    observe_priorities: bool = True
    """Priorities are in the observation (False: No-com)."""
    priority_dynamics: bool = True
    """First-order lag of φ towards c (False: No-dynamics)."""
    stuck_threshold: float = 1.0
    """t_s of Nearest-one (s)."""

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"method.policy={self.policy!r} must be one of {POLICIES}")
        if self.stuck_threshold < 0:
            raise ValueError(f"method.stuck_threshold={self.stuck_threshold!r} must be >= 0")

    @property
    def action_mode(self) -> str:
        """The env action mode this method's policy acts in."""
        from mtorch.modules.scripted import SCRIPTED

        return SCRIPTED[self.policy].action_mode if self.policy in SCRIPTED else "priority"

    def env_config(self, env: TransportConfig, **changes: Any) -> TransportConfig:
        """``env`` turned into this method's variant, with any further field changes."""
        return dataclasses.replace(
            env,
            global_comm=self.global_comm,
            observe_priorities=self.observe_priorities,
            priority_dynamics=self.priority_dynamics,
            action_mode=self.action_mode,
            **changes,
        )


@dataclass
class GridConfig:
    """A grid of evaluation cells: the product of its three axes."""

    n_robots: list[int] = field(default_factory=lambda: [3])
    """N values."""
    n_objects: list[int] = field(default_factory=lambda: [6])
    """M values."""
    heavy_prob: list[float] = field(default_factory=lambda: [0.5])
    """P values."""

    def cells(self) -> list[tuple[int, int, float]]:
        """Every (N, M, P) of the grid, in order."""
        return list(itertools.product(self.n_robots, self.n_objects, self.heavy_prob))

    def check(self, prefix: str, env: TransportConfig) -> None:
        """Raise a ValueError naming ``<prefix>.<axis>`` (the key as typed, e.g. ``grids.A``)
        for an empty axis, a value out of range, or a cell that is not a valid task with
        ``env``'s other fields."""
        for axis in GRID_AXES:
            values = getattr(self, axis)
            if not values:
                raise ValueError(f"{prefix}.{axis}=[] is empty: give at least one value")
            for value in values:
                if axis == "heavy_prob":
                    ok, why = not isinstance(value, bool) and 0.0 <= value <= 1.0, "in [0, 1]"
                else:
                    ok, why = type(value) is int and value >= 1, "integers >= 1"
                if not ok:
                    raise ValueError(f"{prefix}.{axis}={values!r}: {value!r}; values must be {why}")
        for n, m, p in self.cells():
            try:
                dataclasses.replace(env, n_robots=n, n_objects=m, heavy_prob=p)
            except ValueError as error:
                raise ValueError(f"{prefix}: cell (N, M, P) = ({n}, {m}, {p}): {error}") from None


ACTIONS = ("mean", "sample")
"""How ``mtorch-eval`` lets a learned policy act (EvalConfig.action)."""


def check_action(action: str, concentration_scale: float | None, prefix: str) -> None:
    """A ValueError naming ``<prefix>action`` or ``<prefix>concentration_scale`` when they are
    not a known action and, for sampled ones only, a finite factor > 0 (or None)."""
    if action not in ACTIONS:
        raise ValueError(f"{prefix}action={action!r} must be one of {ACTIONS}")
    if concentration_scale is None:
        return
    if not math.isfinite(concentration_scale) or concentration_scale <= 0:
        raise ValueError(
            f"{prefix}concentration_scale={concentration_scale!r} must be a finite number > 0"
        )
    if action != "sample":
        raise ValueError(
            f"{prefix}concentration_scale={concentration_scale!r} sharpens sampled actions: "
            f"it needs {prefix}action=sample, not {prefix}action={action!r}"
        )


GRID_AXES = ("n_robots", "n_objects", "heavy_prob")
"""The env fields an evaluation grid sets per cell."""


@dataclass
class EvalConfig:
    """``mtorch-eval``: methods x grids x trials (SPEC §4)."""

    env: TransportConfig = field(default_factory=lambda: TransportConfig(horizon=600))
    """Task and physics; N, M and P are set per cell by the grids."""
    method_defs: dict[str, MethodConfig] = field(default_factory=dict)
    """Every known method by name (composed from conf/method/)."""
    methods: list[str] = field(default_factory=lambda: ["nearest", "one", "nearest_one"])
    """Names of the methods to evaluate."""
    grids: dict[str, GridConfig] = field(default_factory=dict)
    """Named grids of cells (A: scalability, B: versatility)."""
    trials: int = 100
    """Trials per cell, run as one batched environment; every method sees the same seeds."""
    seed: int = 0
    """Seed of the trial initial states (and of the One policy's draws)."""
    train_seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """Training seeds whose checkpoints are evaluated for learned methods."""
    checkpoint_dir: str = REFERENCE_CHECKPOINTS
    """Learned methods load ``<checkpoint_dir>/<method>/seed<k>.pt`` (or a run dir's
    ``<method>/seed<k>/checkpoints/<run_checkpoint>.pt``); by default the published actors."""
    run_checkpoint: str = "best"
    """Which of a run dir's checkpoints a learned method loads: ``best`` (chosen by
    mtorch-train on held-out trials of its training cells), ``actor`` (the final one),
    ``selected`` (chosen by ``python -m mtorch.eval.select``) or a kept ``actor-<frames>``."""
    device: str = "cpu"
    """Where the evaluation runs."""
    threads: int = 1
    """Torch intra-op threads per job. Evaluation batches are small and one thread is fastest for
    them; more threads than free cores is much slower."""
    jobs: int = 2
    """Processes that evaluate cells in parallel (1: in this process)."""
    per_trial: bool = False
    """Also write ``trials.csv``: one row per trial (success, completion and parallel time,
    returns), for paired comparisons of methods on the same trials."""
    action: str = "mean"
    """How a learned policy acts: "mean", its deterministic action (torchrl's
    ExplorationType.DETERMINISTIC: the mode or mean of its distribution), or "sample", actions
    drawn from it (ExplorationType.RANDOM), from a stream seeded by ``seed``, the cell and the
    training seed, so a run is reproducible. Every results row names it (column ``action``)."""
    concentration_scale: float | None = None
    """With ``action=sample``: every learned stochastic actor's Beta concentrations multiplied by
    this factor (> 0) instead of its checkpoint's own (1 unless trained with
    ``algo.concentration_scale``): the same mean action, samples about that many times less
    spread, between ``sample`` (1) and ``mean`` (the limit). Rows name it in ``action``
    (``sample x30``). None: each checkpoint's own (its training's, or the one ``python -m
    mtorch.eval.select ... scales=[...]`` chose), named in its rows where it is not 1."""
    allow_method_mismatch: bool = False
    """Evaluate a checkpoint even when the method it was trained as (its stored variant flags)
    is not the method it is evaluated as."""

    @property
    def action_label(self) -> str:
        """The ``action`` column of a learned method's rows: mean, sample or sample x<scale>."""
        if self.concentration_scale is None:
            return self.action
        return f"{self.action} x{self.concentration_scale:g}"

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ValueError(f"trials={self.trials!r} must be >= 1")
        check_seeds(seed=self.seed, train_seeds=self.train_seeds)
        if self.jobs < 1 or self.threads < 1:
            raise ValueError(f"jobs={self.jobs!r} and threads={self.threads!r} must be >= 1")
        check_action(self.action, self.concentration_scale, "")
        if not re.fullmatch(r"[\w.-]+", self.run_checkpoint) or self.run_checkpoint.endswith(".pt"):
            raise ValueError(
                f"run_checkpoint={self.run_checkpoint!r} must name a file of a run's checkpoints/ "
                "without '.pt': best, actor, selected or actor-<frames>"
            )
        unknown = [m for m in self.methods if m not in self.method_defs]
        if unknown:
            raise ValueError(f"methods={unknown} unknown; known: {sorted(self.method_defs)}")
        if not self.grids:
            raise ValueError("grids is empty: give at least one grid of cells")
        example = next(iter(self.grids))
        for axis in GRID_AXES:  # the grids set these per cell: a value here would be ignored
            value, default = getattr(self.env, axis), TransportConfig.__dataclass_fields__[axis]
            if value != default.default:
                raise ValueError(
                    f"env.{axis}={value!r}: mtorch-eval takes N, M and P from the grids, "
                    f"so override the grid instead, e.g. grids.{example}.{axis}=[{value}]"
                )
        for name, grid in self.grids.items():
            grid.check(f"grids.{name}", self.env)


@dataclass
class ESPhase:
    """The evolution-strategies phase that may follow an algorithm's own (MADDPG's, PPO's):
    fine-tuning of the actor on the evaluation objective (mtorch/algos/es.py) [ours]."""

    es_iterations: int = 0
    """Iterations of evolution-strategies fine-tuning after the algorithm's own phase
    (mtorch/algos/es.py) [ours]; 0 skips the phase."""
    es_frames: int = 0
    """Frames (scenario steps) the ES phase may roll: it ends after the iteration that reaches
    them, if that comes before es_iterations; 0: no limit. With it every method stops at the same
    training budget, whatever the length of its trials."""
    es_pairs: int = 6
    """Antithetic pairs of parameter perturbations per ES iteration."""
    es_sigma: float = 0.003
    """Std of the ES perturbation of every actor parameter."""
    es_lr: float = 5e-4
    """Adam learning rate of the ES phase."""
    es_trials: int = 300
    """Fresh trials at the training cell that every perturbed actor of one ES iteration rolls."""
    es_failure_time: float = 1500.0
    """Cost (s) of a failed trial in the ES objective, the mean completion time."""
    es_eval_every: int = 5
    """ES iterations between held-out evaluations (which choose best.pt)."""

    def _check_es(self) -> None:
        for name in ("es_pairs", "es_trials", "es_eval_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"algo.{name}={getattr(self, name)!r} must be >= 1")
        for name in ("es_iterations", "es_frames"):
            if getattr(self, name) < 0:
                raise ValueError(f"algo.{name}={getattr(self, name)!r} must be >= 0")
        for name in ("es_sigma", "es_lr", "es_failure_time"):
            if not getattr(self, name) > 0:
                raise ValueError(f"algo.{name}={getattr(self, name)!r} must be > 0")


@dataclass
class AlgoConfig(ESPhase):
    """MADDPG from torchrl parts. Starting point: the study's settings (SPEC §2)."""

    name: str = "maddpg"
    """The recipe's name (its YAML in conf/algo/ sets it); checkpoints record it."""

    num_envs: int = 256
    """Scenarios collected in parallel (one batched env)."""
    collect_steps: int = 16
    """Env steps per scenario in each collected batch (frames per batch = num_envs x this)."""
    total_frames: int = 30_000_000
    """Frames (scenario steps) to collect; the study's 2e5 episodes x 150 steps = 3e7. 0: no
    MADDPG phase (a warm start, then ES fine-tuning, for example)."""
    init_random_frames: int = 50_000
    """Frames collected before the first update."""
    buffer_size: int = 1_000_000
    """Replay buffer capacity (transitions)."""
    batch_size: int = 1024
    """Transitions per update."""
    updates_per_batch: int = 4
    """Optimiser steps per collected batch (the update-to-data ratio)."""
    gamma: float = 0.99
    """Discount."""
    n_steps: int = 1
    """Steps of the return behind each critic target (torchrl MultiStepTransform on the replay
    buffer): 1 is TD(0); more lets a late deadlock reach the value of the actions behind it
    sooner [ours]."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic."""
    tau: float = 0.005
    """Soft target update rate (torchrl SoftUpdate)."""
    max_grad_norm: float = 10.0
    """Gradient clipping norm, actor and critic."""
    depth: int = 4
    """Hidden layers, actor and critic."""
    num_cells: int = 64
    """Units per hidden layer."""
    action_margin: float = 0.0
    """The actor's tanh maps to [−m, 1 + m] and the env clips the action to [0, 1] [ours]. With
    m = 0.05 the bounds themselves (a zero reference, a copied priority of 0) are reached at a
    finite output, so a cloned expert's exact 0s can be imitated (docs/training.md); 0 is SPEC
    §2's [0, 1], the mapping of the published actors."""
    critic_state: bool = False
    """The centralised critic also sees the env state (all priorities, object positions,
    velocities, delivery flags and masses) besides o_1..o_N and a_1..a_N [ours]."""
    sigma_init: float = 0.3
    """Std of the additive Gaussian exploration noise at the start."""
    sigma_end: float = 0.05
    """Std of the exploration noise after annealing."""
    anneal_frames: int = 15_000_000
    """Frames over which the noise std is annealed from sigma_init to sigma_end."""
    warm_start: str = "none"
    """"none", or the scripted priority action to behaviour-clone before MADDPG ("handset":
    SPEC §5's; "eager_handset": ours, see mtorch/modules/scripted.py). The cloning term
    (bc_weight) imitates the same policy, or "handset" when this is "none"."""
    warm_start_frames: int = 200_000
    """Frames of hand-set rollouts used for the behaviour-cloning warm start."""
    bc_weight: float = 0.0
    """Weight of a behaviour-cloning term that pulls the actor towards the hand-set action on
    replayed observations (as in TD3+BC); 0 turns it off."""
    bc_anneal_frames: int = 0
    """Frames over which bc_weight decays linearly to 0; 0 keeps it constant."""
    critic_warmup_frames: int = 0
    """Frames during which only the critic is updated (lets it learn the warm-started policy's
    value before its gradient steers the actor)."""

    def __post_init__(self) -> None:
        positive = (
            "num_envs",
            "collect_steps",
            "buffer_size",
            "batch_size",
            "depth",
            "num_cells",
            "anneal_frames",
            "n_steps",
        )
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"algo.{name}={getattr(self, name)!r} must be >= 1")
        for name in (
            "total_frames",
            "init_random_frames",
            "updates_per_batch",
            "warm_start_frames",
            "critic_warmup_frames",
            "bc_weight",
            "bc_anneal_frames",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"algo.{name}={getattr(self, name)!r} must be >= 0")
        self._check_es()
        if not 0 <= self.action_margin <= 1:
            raise ValueError(f"algo.action_margin={self.action_margin!r} must be in [0, 1]")
        if not 0 <= self.gamma <= 1:
            raise ValueError(f"algo.gamma={self.gamma!r} must be in [0, 1]")
        if not 0 < self.tau <= 1:
            raise ValueError(f"algo.tau={self.tau!r} must be in (0, 1]")
        if not self.sigma_init >= self.sigma_end >= 0:
            raise ValueError(f"algo.sigma_end={self.sigma_end!r} must be in [0, sigma_init]")
        if self.warm_start not in ("none", *EXPERTS):
            raise ValueError(
                f"algo.warm_start={self.warm_start!r} must be 'none' or one of {EXPERTS}"
            )

    @property
    def expert(self) -> str:
        """The scripted policy that the warm start and the cloning term imitate."""
        return "handset" if self.warm_start == "none" else self.warm_start

    def bc_weight_at(self, frames: int) -> float:
        """The behaviour-cloning weight after ``frames`` frames."""
        if self.bc_anneal_frames == 0:
            return self.bc_weight
        return self.bc_weight * max(0.0, 1.0 - frames / self.bc_anneal_frames)

    @property
    def frames_per_batch(self) -> int:
        """Frames in one collected batch."""
        return self.num_envs * self.collect_steps


@dataclass
class PPOConfig(ESPhase):
    """MAPPO / IPPO from torchrl parts (mtorch/algos/ppo.py): the structured policy trained
    on-policy from scratch, with no expert anywhere in it [ours]."""

    name: str = "mappo"
    """"mappo": a centralised value over every robot's observation; "ippo": each robot's own."""
    num_envs: int = 256
    """Scenarios collected in parallel (one batched env)."""
    rollout_steps: int = 64
    """Env steps per scenario in each collected batch (frames per batch = num_envs x this)."""
    total_frames: int = 30_000_000
    """Frames (scenario steps) to collect; the study's budget is 3e7."""
    epochs: int = 4
    """Passes of PPO over each collected batch."""
    minibatch_size: int = 4096
    """Transitions (scenario steps, all robots) per optimiser step."""
    lr: float = 3e-4
    """Adam learning rate, actor and value."""
    lr_end: float = 3e-4
    """Learning rate at the end of the budget (linear schedule); lr keeps it constant."""
    gamma: float = 0.99
    """Discount."""
    step_cost: float = 0.0
    """Reward shaping [ours]: subtracted from the reward of every step the learner trains on.
    Episodes end when every object is delivered, so this prices the completion time (TT) and a
    deadlock costs step_cost per step for ever. The logged R1, R2 and returns are unshaped."""
    comm_cost: float = 0.0
    """Reward shaping [ours]: subtracted from the team's reward of a step once for every robot
    that sent (d_i = 1) and once for every robot that listened (σ_i = 1) in it, a price on
    communication, so that robots broadcast and answer only where it pays. A variant without
    global communication (Local and below) never pays it: its sends reach no one. Logged
    returns are unshaped."""
    gae_lambda: float = 0.95
    """λ of generalised advantage estimation (torchrl GAE; truncated episodes bootstrap)."""
    clip_epsilon: float = 0.2
    """PPO ratio clip."""
    clip_value: bool = True
    """Clip the value targets' change to clip_epsilon around the collected values."""
    entropy_coef: float = 0.01
    """Entropy bonus at the start."""
    entropy_coef_end: float = 0.001
    """Entropy bonus at the end of the budget (linear schedule)."""
    concentration_scale: float = 1.0
    """Multiplies both concentrations of the policy's Betas at the start [ours]: the same mean
    action, a sampling noise about this many times smaller in variance."""
    concentration_scale_end: float = 1.0
    """The multiplier at the end of the budget (geometric schedule): above 1, the learner's own
    actions approach the mean action that evaluation scores, so a stall that only the noise
    breaks comes to cost it return. Checkpoints keep the multiplier they were saved at, which
    ``mtorch-eval action=sample`` samples with."""
    critic_coef: float = 0.5
    """Weight of the value loss."""
    normalize_advantage: bool = True
    """Standardise advantages per minibatch."""
    max_grad_norm: float = 1.0
    """Gradient clipping norm."""
    depth: int = 4
    """Hidden layers, actor and value."""
    num_cells: int = 64
    """Units per hidden layer."""
    activation: str = "relu"
    """Hidden activation, actor and value: relu (the study's) or tanh (the recipe published
    before; docs/experiments.md compares them)."""
    gates: str = "continuous"
    """Send/listen gates: "continuous" draws Beta values the env thresholds at 0.5 (SPEC §2);
    "bernoulli" draws 0 or 1 (docs/experiments.md compares them)."""
    stuck_clock: bool = False
    """The actor also reads its robot's stuck clock (s at its selected object while that does
    not move, the clock Nearest-one's rule reads) [ours]: memory that the study's o_i lacks, so
    a deterministic actor can act differently the longer a deadlock lasts. Not the study's
    Ours: runs with it are named for it (method=ours_clock)."""
    critic_state: bool = True
    """The value also sees the env state (all priorities, object positions, velocities,
    delivery flags and masses) [ours]; the actor never does."""
    extra_cells: list[Any] = field(default_factory=list)
    """Cells [N, M] (or [N, M, P]; P defaults to the env's) trained on beside the env's own, a
    curriculum over team sizes [ours]: each has num_envs scenarios of its own and its own value,
    the actor is shared, and every optimiser step takes one minibatch of each. [] trains on the
    env's cell alone, as the study does. E.g. 'algo.extra_cells=[[6,10]]'."""

    def __post_init__(self) -> None:
        if self.name not in ("mappo", "ippo"):
            raise ValueError(f"algo.name={self.name!r} must be mappo or ippo")
        self._check_es()
        for name in ("num_envs", "rollout_steps", "epochs", "minibatch_size", "depth"):
            if getattr(self, name) < 1:
                raise ValueError(f"algo.{name}={getattr(self, name)!r} must be >= 1")
        if self.num_cells < 1 or self.total_frames < 0:
            raise ValueError(
                f"algo.num_cells={self.num_cells!r} must be >= 1 and "
                f"algo.total_frames={self.total_frames!r} >= 0"
            )
        for name in (
            "lr",
            "lr_end",
            "clip_epsilon",
            "max_grad_norm",
            "concentration_scale",
            "concentration_scale_end",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"algo.{name}={getattr(self, name)!r} must be > 0")
        for name in ("gamma", "gae_lambda"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"algo.{name}={getattr(self, name)!r} must be in [0, 1]")
        for name in (
            "entropy_coef",
            "entropy_coef_end",
            "critic_coef",
            "step_cost",
            "comm_cost",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"algo.{name}={getattr(self, name)!r} must be >= 0")
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"algo.activation={self.activation!r} must be tanh or relu")
        if self.gates not in ("bernoulli", "continuous"):
            raise ValueError(f"algo.gates={self.gates!r} must be bernoulli or continuous")
        if self.stuck_clock and (self.es_iterations or self.es_frames):
            raise ValueError(
                "algo.stuck_clock=true has no ES phase (ES perturbs actors that read the "
                f"observation alone): set algo.es_iterations=0, not {self.es_iterations!r}"
            )
        for cell in self.extra_cells:
            numbers = isinstance(cell, typing.Sequence | ListConfig) and all(
                isinstance(x, int | float) and not isinstance(x, bool) for x in cell
            )
            if (
                not numbers
                or len(cell) not in (2, 3)
                or any(x < 1 or x != int(x) for x in cell[:2])
            ):
                raise ValueError(
                    f"algo.extra_cells entry {list(cell)!r} must be [N, M] or [N, M, P] "
                    "with integers N, M >= 1"
                )
            if len(cell) == 3 and not 0 <= cell[2] <= 1:
                raise ValueError(f"algo.extra_cells entry {list(cell)!r}: P must be in [0, 1]")

    @property
    def frames_per_batch(self) -> int:
        """Frames in one collected batch of one cell."""
        return self.num_envs * self.rollout_steps

    def training_cells(self, env: TransportConfig) -> list[TransportConfig]:
        """``env`` and, after it, ``env`` at each of ``extra_cells``."""
        extra = [
            dataclasses.replace(
                env,
                n_robots=int(cell[0]),
                n_objects=int(cell[1]),
                heavy_prob=float(cell[2]) if len(cell) == 3 else env.heavy_prob,
            )
            for cell in self.extra_cells
        ]
        return [env, *extra]

    def schedule(self, frames: int) -> tuple[float, float]:
        """(learning rate, entropy coefficient) after ``frames`` frames: linear over the budget."""
        done = min(frames / max(self.total_frames, 1), 1.0)
        lr = self.lr + (self.lr_end - self.lr) * done
        return lr, self.entropy_coef + (self.entropy_coef_end - self.entropy_coef) * done

    def concentration_scale_at(self, frames: int) -> float:
        """The Betas' concentration multiplier after ``frames`` frames: geometric over the budget."""
        done = min(frames / max(self.total_frames, 1), 1.0)
        start, end = self.concentration_scale, self.concentration_scale_end
        return start * (end / start) ** done


def cell_name(cell: TransportConfig, first: TransportConfig) -> str:
    """An extra training cell's name in the logged metrics (``eval/<name>/…``): ``<N>x<M>``, and
    ``_P<P>`` after it where its P is not the first (the study's) cell's."""
    name = f"{cell.n_robots}x{cell.n_objects}"
    return name if cell.heavy_prob == first.heavy_prob else f"{name}_P{cell.heavy_prob:g}"


@dataclass
class TrainConfig:
    """``mtorch-train``: one method, one seed."""

    env: TransportConfig = field(default_factory=TransportConfig)
    """Training task (SPEC: N=3, M=6, K=2, P=0.5, 150-step episodes)."""
    method: MethodConfig = field(default_factory=MethodConfig)
    """Which learned variant (ours, local, nocom, nodynamics)."""
    algo: Any = None
    """The learning algorithm and its hyperparameters: AlgoConfig (MADDPG, with its warm start
    and ES phases) or PPOConfig (MAPPO / IPPO), chosen with ``algo=...`` (conf/algo/)."""
    seed: int = 0
    """Seed of everything random in the run."""
    device: str = "cpu"
    """Where the run trains."""
    logger: str = "csv"
    """torchrl logger backend: csv, tensorboard or wandb."""
    eval_every: int = 1_000_000
    """Frames between evaluations on held-out seeds at the training cell."""
    eval_trials: int = 100
    """Trials of each periodic evaluation."""
    eval_horizon: int = 600
    """Horizon of those trials (steps); SPEC §4 evaluates at 600 s."""
    eval_seed: int = 1_000_003
    """Seed of the held-out evaluation trials (never a training seed)."""
    eval_action: str = "mean"
    """How the actor acts in those evaluations, which choose ``best.pt``: "mean", or "sample"
    (an on-policy algorithm's stochastic actor; the draws come from a stream seeded by
    ``eval_seed`` and the cell, the same at every evaluation), as mtorch-eval's ``action``."""
    eval_concentration_scale: float | None = None
    """With ``eval_action=sample``: the Betas' concentration factor in those evaluations, as
    mtorch-eval's ``concentration_scale`` (None: the actor's own)."""
    keep_evaluated: bool = False
    """Also keep the actor of every evaluation of the algorithm's iterations (not of an ES phase
    after them), ``checkpoints/actor-<frames>.pt``, for studying a run's actors after it;
    ``best.pt`` is still chosen on the held-out trials."""
    checkpoint_every: int = 1_000_000
    """Frames between periodic checkpoints."""
    resume: bool = False
    """Continue from the run dir's last checkpoint if there is one."""
    progress: bool = True
    """Show a tqdm progress bar."""
    threads: int = 0
    """Torch intra-op threads; 0 keeps torch's default (all cores)."""
    matmul_precision: str = "highest"
    """``torch.set_float32_matmul_precision`` for the run: "highest" (the default; MKL's
    float32 products, bit for bit the published runs), or "medium", which lets torch hand float32
    products to oneDNN, allowed to compute them in bfloat16 where the CPU can. On the AMD EPYC
    of these docs oneDNN keeps float32 accuracy and runs the PPO update's products 1.9-3.5x faster
    than MKL (docs/speed.md, "Float32 products through oneDNN"); on a CPU with bfloat16 matrix
    units (Intel AMX) it may round their inputs to bfloat16."""

    def __post_init__(self) -> None:
        if self.matmul_precision not in ("highest", "high", "medium"):
            raise ValueError(
                f"matmul_precision={self.matmul_precision!r} must be highest, high or medium"
            )
        if self.algo is None:  # Hydra's defaults always choose one; MADDPG for plain Python
            self.algo = AlgoConfig()
        if self.method.policy != "learned":
            raise ValueError(f"method.policy={self.method.policy!r}: only learned methods train")
        if self.logger not in ("csv", "tensorboard", "wandb"):
            raise ValueError(f"logger={self.logger!r} must be csv, tensorboard or wandb")
        check_seeds(seed=self.seed, eval_seed=self.eval_seed)
        if self.threads < 0:
            raise ValueError(f"threads={self.threads!r} must be >= 0 (0: torch's default)")
        for name in ("eval_every", "checkpoint_every", "eval_trials", "eval_horizon"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 1")
        check_action(self.eval_action, self.eval_concentration_scale, "eval_")
        if self.eval_action == "sample" and not isinstance(self.algo, PPOConfig):
            raise ValueError(
                "eval_action=sample needs a stochastic actor (algo=mappo or algo=ippo); "
                f"this algo's actor is deterministic ({type(self.algo).__name__})"
            )
        if isinstance(self.algo, PPOConfig):
            cells = [
                (c.n_robots, c.n_objects, c.heavy_prob) for c in self.algo.training_cells(self.env)
            ]
            if len(set(cells)) < len(cells):
                raise ValueError(
                    f"algo.extra_cells={[list(c) for c in self.algo.extra_cells]!r} names a "
                    f"cell twice (with the env's own, N, M, P: {cells})"
                )


def register_configs() -> None:
    """Put the schemas in Hydra's ConfigStore, for the YAMLs' ``defaults`` to name."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="eval_schema", node=EvalConfig)
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(group="algo", name="algo_schema", node=AlgoConfig)
    cs.store(group="algo", name="ppo_schema", node=PPOConfig)
    cs.store(group="env", name="transport_schema", node=TransportConfig)
    cs.store(group="method", name="method_schema", node=MethodConfig)


def check_seeds(**seeds: int | list[int]) -> None:
    """Seeds are integers >= 0 (numpy's and torch's generators refuse negative ones)."""
    for name, value in seeds.items():
        if any(seed < 0 for seed in (value if isinstance(value, list) else [value])):
            raise ValueError(f"{name}={value!r}: seeds must be >= 0")


@contextlib.contextmanager
def usage_errors(prog: str) -> Iterator[None]:
    """Within: a ValueError or FileNotFoundError (a bad value or a missing input, found before any
    work) ends the command with one line that names it, exit status 2 as argparse's usage errors,
    instead of a traceback."""
    try:
        yield
    except (ValueError, FileNotFoundError) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        raise SystemExit(2) from None


def without_keys(overrides: list[str], *keys: str) -> list[str]:
    """``overrides`` (``key=value``, ``+key=...``, ``~key``) less those of ``keys``."""
    return [o for o in overrides if o.split("=", 1)[0].lstrip("+~") not in keys]


def compose_config(name: str, overrides: list[str]) -> DictConfig:
    """``conf/<name>.yaml`` composed with ``overrides``, inside a running Hydra app or outside
    any (the schemas registered, :func:`register_configs`)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    register_configs()
    if GlobalHydra.instance().is_initialized():
        return compose(name, overrides)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(name, overrides)


def error_line(error: BaseException) -> str:
    """``error`` and the reason Hydra or OmegaConf chained to it, on one line."""
    cause = f": {error.__cause__}" if error.__cause__ else ""
    return " ".join(f"{error}{cause}".split())


def to_typed(cfg: DictConfig, schema: type) -> Any:
    """Convert a composed config to its dataclass, refusing keys the schema does not have.

    ``OmegaConf.to_object`` silently drops keys added with ``+key=value``; they fail here.
    """
    _reject_unknown(cfg, schema, prefix="")
    return OmegaConf.to_object(cfg)


def _reject_unknown(node: Any, schema: Any, prefix: str) -> None:
    if isinstance(node, ListConfig) or not isinstance(node, DictConfig):
        return
    if schema is Any:  # a field that takes one of several schemas (TrainConfig.algo)
        schema = OmegaConf.get_type(node)
    if dataclasses.is_dataclass(schema):
        hints = typing.get_type_hints(schema)  # field name -> resolved type
        for key in node:
            if key not in hints:
                raise ValueError(
                    f"unknown config key {prefix + str(key)!r}; "
                    f"{schema.__name__} has {sorted(hints)}"
                )
            _reject_unknown(node[key], hints.get(key), f"{prefix}{key}.")
    elif getattr(schema, "__origin__", None) is dict:
        value_type = schema.__args__[1]
        for key in node:
            _reject_unknown(node[key], value_type, f"{prefix}{key}.")
