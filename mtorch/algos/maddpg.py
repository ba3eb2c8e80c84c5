"""MADDPG (``algo=maddpg`` and its recipes): the study's algorithm, from torchrl parts.

Each iteration, as in Lowe et al. (2017)'s algorithm box:
1. the ``Collector`` rolls the shared deterministic actor with additive Gaussian noise (σ
   annealed) for ``collect_steps`` steps in ``num_envs`` scenarios, and the transitions enter
   the replay buffer (as n-step ones with ``n_steps > 1``);
2. after ``init_random_frames``, ``updates_per_batch`` times: sample a batch, step the
   centralised critic Q(o_1..o_N, a_1..a_N) on its TD target (``DDPGLoss``, target networks) and
   the actor on −Q (plus an optional behaviour-cloning term on replayed observations, as in
   TD3+BC), clip gradients, soft-update the targets.

Optionally a warm start (mtorch/algos/bc.py) clones a scripted action into the actor first and
pre-fills the buffer with its transitions.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.data.replay_buffers.writers import RoundRobinWriter
from torchrl.envs.transforms import MultiStepTransform
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from mtorch.algos.bc import clamp_target, clone_expert
from mtorch.algos.rollout import EpisodeReturns, whole_batches
from mtorch.config import AlgoConfig
from mtorch.envs import TransportEnv
from mtorch.modules.actor import GLOBAL_STATE, make_actor, make_critic
from mtorch.modules.scripted import SCRIPTED

EXPERT = ("agents", "expert_action")  # the hand-set action, target of the cloning term
STEPS = ("agents", "steps_to_next_obs")  # steps behind an n-step target (read by the TD0 estimator)
STORED_KEYS = [  # what a transition keeps in the replay buffer
    ("agents", "observation"),
    ("agents", "action"),
    ("next", "agents", "observation"),
    ("next", "agents", "reward"),
    ("next", "agents", "done"),
    ("next", "agents", "terminated"),
]


class MADDPG:
    """One MADDPG run's learner, buffer and collector; ``step()`` is one collected batch and its
    updates. The replay buffer is saved and loaded by ``dump`` / ``load`` (a folder), the rest by
    ``state_dict`` / ``load_state_dict``."""

    def __init__(self, algo: AlgoConfig, env: TransportEnv, device: str) -> None:
        self.algo, self.env, self.device = algo, env, device
        self.actor = make_actor(env, algo.depth, algo.num_cells, algo.action_margin).to(device)
        self.architecture = {
            "depth": algo.depth,
            "num_cells": algo.num_cells,
            "action_margin": algo.action_margin,
        }
        critic = make_critic(env, algo.depth, algo.num_cells, algo.critic_state).to(device)
        self.cloning = algo.bc_weight > 0  # the replayed hand-set action is needed only then
        stored = STORED_KEYS + ([EXPERT] if self.cloning else [])
        if algo.critic_state:
            stored += GLOBAL_STATE + [("next", *k) for k in GLOBAL_STATE]
        if algo.n_steps > 1:
            stored += [STEPS]
        self.stored = stored
        self.noise = AdditiveGaussianModule(
            spec=env.full_action_spec_unbatched[env.action_key].to(device),
            sigma_init=float(algo.sigma_init),
            sigma_end=float(algo.sigma_end),
            annealing_num_steps=algo.anneal_frames,
            action_key=env.action_key,
            device=device,
        )
        self.explore = TensorDictSequential(self.actor, self.noise)
        self.expert = SCRIPTED[algo.expert](env.cfg.n_neighbours, action_key=EXPERT)

        # -- loss and target updates ---------------------------------------------------------
        self.loss = DDPGLoss(
            actor_network=self.actor,
            value_network=critic,
            delay_actor=True,
            delay_value=True,
            loss_function="l2",
        )
        self.loss.set_keys(
            state_action_value=("agents", "state_action_value"),
            reward=env.reward_key,
            done=("agents", "done"),
            terminated=("agents", "terminated"),
        )
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=algo.gamma)
        self.loss.value_estimator.set_keys(steps_to_next_obs=STEPS)
        self.target_update = SoftUpdate(self.loss, tau=algo.tau)
        self.optimisers = {  # foreach: bit for bit the per-tensor loop, faster (ppo.py)
            "actor": torch.optim.Adam(
                self.loss.actor_network_params.flatten_keys().values(),
                lr=algo.actor_lr,
                foreach=True,
            ),
            "critic": torch.optim.Adam(
                self.loss.value_network_params.flatten_keys().values(),
                lr=algo.critic_lr,
                foreach=True,
            ),
        }

        # -- buffer --------------------------------------------------------------------------
        self.writer = RoundRobinWriter()
        self.buffer = ReplayBuffer(
            storage=LazyTensorStorage(algo.buffer_size, device=device),
            sampler=RandomSampler(),
            writer=self.writer,
            batch_size=algo.batch_size,
        )
        self.to_buffer = Transitions(self.buffer, stored, algo, env.reward_key)
        self.returns = EpisodeReturns(env.num_envs, device)
        self.frames = self.updates = 0
        self.timers = {"collect": 0.0, "update": 0.0}
        self.collector = None

    def warm_start(self, seed: int) -> dict[str, float]:
        """Clone ``algo.warm_start`` into the actor and pre-fill the buffer with its transitions
        (nothing when it is "none")."""
        if self.algo.warm_start == "none":
            return {}
        return clone_expert(
            self.actor,
            self.env.cfg,
            self.algo,
            self.device,
            seed=seed,
            # its own n-step tail: the clone's rollouts are another stream than the collector's
            to_buffer=Transitions(self.buffer, self.stored, self.algo, self.env.reward_key),
        )

    def start(self) -> None:
        """Build the collector: its first reset continues a restored env."""
        algo, remaining = self.algo, self.algo.total_frames - self.frames
        self.collector = Collector(
            self.env,
            self.explore,
            frames_per_batch=algo.frames_per_batch,
            total_frames=max(
                whole_batches(remaining, algo.frames_per_batch), algo.frames_per_batch
            ),
            init_random_frames=whole_batches(
                algo.init_random_frames - self.frames, algo.frames_per_batch
            ),
            device=self.device,
            auto_register_policy_transforms=False,
        )
        self._batches = iter(self.collector) if remaining > 0 else iter(())

    def done(self) -> bool:
        return self.frames >= self.algo.total_frames

    def step(self) -> dict[str, float]:
        """Collect one batch, store it, and run ``updates_per_batch`` updates."""
        algo, metrics = self.algo, {}
        tick = time.perf_counter()
        data = next(self._batches)
        self.timers["collect"] += time.perf_counter() - tick
        if self.cloning:
            expert_action = self.expert(data.reshape(-1)).get(EXPERT)
            data.set(EXPERT, expert_action.reshape(data.get(self.env.action_key).shape))
        metrics.update(self.returns.update(data))
        self.to_buffer(data)
        self.frames += data.numel()
        self.noise.step(data.numel())

        tick = time.perf_counter()
        if self.frames >= algo.init_random_frames and len(self.buffer) >= algo.batch_size:
            for _ in range(algo.updates_per_batch):
                batch = self.buffer.sample()
                losses = self.loss(batch)
                actor_loss = losses["loss_actor"]
                bc_weight = algo.bc_weight_at(self.frames)
                if bc_weight > 0:
                    imitation = self._imitation_loss(batch)
                    actor_loss = actor_loss + bc_weight * imitation
                    metrics["train/loss_bc"] = imitation.item()
                # while the critic warms up (after a warm start) only the critic learns
                critic_only = self.frames < algo.critic_warmup_frames
                total = losses["loss_value"] + (0.0 if critic_only else actor_loss)
                for opt in self.optimisers.values():
                    opt.zero_grad(set_to_none=True)
                total.backward()
                for opt in self.optimisers.values():
                    torch.nn.utils.clip_grad_norm_(
                        opt.param_groups[0]["params"], algo.max_grad_norm
                    )
                    opt.step()
                self.target_update.step()
                self.updates += 1
            metrics["train/loss_actor"] = losses["loss_actor"].item()
            metrics["train/loss_value"] = losses["loss_value"].item()
        self.timers["update"] += time.perf_counter() - tick
        metrics["train/sigma"] = self.noise.sigma.item()
        return metrics

    def _imitation_loss(self, batch: TensorDictBase) -> torch.Tensor:
        """Mean squared distance of the actor's action to the hand-set action (inside the range
        that tanh can reach)."""
        predicted = self.actor(batch.select(("agents", "observation"))).get(self.env.action_key)
        target = clamp_target(batch.get(EXPERT), self.algo.action_margin)
        return torch.nn.functional.mse_loss(predicted, target)

    def close(self) -> None:
        if self.collector is not None:
            self.collector.shutdown()

    def summary(self) -> dict[str, float]:
        return {
            "train/updates": self.updates,
            "time/collect_s": self.timers["collect"],
            "time/update_s": self.timers["update"],
        }

    def state_dict(self) -> dict:
        return {
            "loss": self.loss.state_dict(),
            "noise": self.noise.state_dict(),
            "optimisers": {name: opt.state_dict() for name, opt in self.optimisers.items()},
            "n_step_tail": self.to_buffer.state_dict(),
            "returns": self.returns.state_dict(),
            "frames": self.frames,
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.noise.load_state_dict(state["noise"])
        for name, opt in self.optimisers.items():
            opt.load_state_dict(state["optimisers"][name])
        self.to_buffer.load_state_dict(state["n_step_tail"])
        self.returns.load_state_dict(state["returns"])
        self.frames, self.updates = state["frames"], state["updates"]

    def dump(self, folder: Path) -> None:
        """The stored transitions as a memory-mapped TensorDict, and the writer's cursor. Only
        what is stored is written (torchrl's ``ReplayBuffer.dumps`` writes the whole capacity)."""
        folder.mkdir(parents=True)
        stored = len(self.buffer)
        if stored:
            self.buffer.storage[:stored].memmap(folder / "transitions")
        torch.save(self.writer.state_dict(), folder / "writer.pt")

    def load(self, folder: Path) -> None:
        if (folder / "transitions").exists():
            self.buffer.extend(TensorDict.load_memmap(folder / "transitions"))
        self.writer.load_state_dict(torch.load(folder / "writer.pt", weights_only=True))


class Transitions:
    """Adds collected ``[num_envs, T]`` batches to the replay buffer as single transitions, each
    turned into an n-step one by torchrl's ``MultiStepTransform`` when ``algo.n_steps > 1``.

    The transform keeps the last ``n_steps`` frames of each batch to complete them with the next,
    so a transition enters the buffer ``n_steps`` frames late. Its done flags are gathered with
    the n-th next observation (``done_keys=[]``), so a transition whose episode ends inside its
    window does not bootstrap from the terminal observation.
    """

    def __init__(self, buffer: ReplayBuffer, stored: list, algo: AlgoConfig, reward_key) -> None:
        self.buffer, self.stored, self.reward_key = buffer, stored, reward_key
        self.multi_step = None
        if algo.n_steps > 1:
            self.multi_step = MultiStepTransform(
                algo.n_steps, algo.gamma, reward_keys=[reward_key], done_key="done", done_keys=[]
            )

    def __call__(self, data: TensorDictBase) -> None:
        if self.multi_step is not None:
            data = self.multi_step.inv(data)
            if data is None:  # not yet n_steps + 1 frames
                return
            steps = data.get("steps_to_next_obs")
            shape = data.get(("next", *self.reward_key)).shape
            data.set(STEPS, steps.reshape(*steps.shape, 1, 1).expand(shape))
        self.buffer.extend(data.select(*self.stored).reshape(-1))

    def state_dict(self) -> dict:
        """The transform's pending frames, as plain tensors (a checkpoint loads weights-only)."""
        tail = None if self.multi_step is None else self.multi_step._buffer
        if tail is None:
            return {"tail": None}
        return {"tail": tail.to_dict(), "batch_size": list(tail.batch_size)}

    def load_state_dict(self, state: dict) -> None:
        if self.multi_step is not None and state["tail"] is not None:
            self.multi_step._buffer = TensorDict(state["tail"], batch_size=state["batch_size"])
