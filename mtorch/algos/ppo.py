"""MAPPO and IPPO (``algo=mappo``, ``algo=ippo``): on-policy PPO of the structured policy from
scratch, from torchrl parts.

Each iteration, as in the algorithm box of Yu et al. (2022):
1. the ``Collector`` rolls the shared stochastic actor (mtorch/modules/policy.py) for
   ``rollout_steps`` steps in ``num_envs`` scenarios; a truncated episode is ``done`` but not
   ``terminated``, so GAE bootstraps from the value of its last observation and a late deadlock
   costs the return it forgoes;
2. ``GAE`` turns rewards and values into advantages and value targets, once per batch;
3. ``epochs`` passes over the batch in shuffled minibatches step ``MAPPOLoss`` (centralised
   value) or ``IPPOLoss`` (per-robot value): clipped ratio, clipped value targets, entropy bonus,
   advantages standardised per minibatch, the gradient clipped;
4. the learning rate and the entropy bonus follow linear schedules over the budget, and the
   Betas' concentration multiplier (``algo.concentration_scale``, 1 by default) a geometric one,
   changed between batches so that each batch is updated under the policy that collected it.

``algo.step_cost`` [ours] subtracts a constant from every reward the learner sees (after the
unshaped returns are logged): the shaped return prices each step before the last delivery.
``algo.comm_cost`` [ours] subtracts a constant per robot that sent and per robot that listened.

With ``algo.extra_cells`` the run trains on several cells (team sizes) at once [ours]: each
cell has its own scenarios, collector, value network and loss; the actor's parameters are one
set, tied into a wrapper per team size; every optimiser step sums one minibatch of each cell.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from torchrl.collectors import Collector
from torchrl.objectives import ValueEstimators
from torchrl.objectives.multiagent import IPPOLoss, MAPPOLoss

from mtorch.algos.rollout import EpisodeReturns, whole_batches
from mtorch.config import PPOConfig, cell_name
from mtorch.envs import TransportEnv
from mtorch.modules.policy import (
    LOG_PROB,
    VALUE,
    make_stochastic_actor,
    make_value,
    tie_actor,
)

LOSSES = {"mappo": MAPPOLoss, "ippo": IPPOLoss}


@dataclass
class Cell:
    """One training cell: its scenarios, the shared actor as it acts there, its value and loss,
    the returns of its episodes and (after ``start()``) its collector."""

    env: TransportEnv
    actor: torch.nn.Module
    value: torch.nn.Module
    loss: torch.nn.Module
    returns: EpisodeReturns
    batches: object = None
    collector: Collector | None = None


class PPO:
    """One PPO run's learner and collectors; ``step()`` is one iteration (collect, then update).

    ``envs``: the training cells' envs, the study's cell first (mtorch/train.py builds them from
    ``algo.training_cells``). ``state_dict`` / ``load_state_dict`` hold everything but the envs
    (the driver snapshots them) and the global torch RNG, so that a resumed run continues exactly.
    """

    def __init__(self, algo: PPOConfig, envs: list[TransportEnv], device: str) -> None:
        self.algo, self.env = algo, envs[0]
        self.actor_args = {  # make_stochastic_actor's, for every cell's team size
            "depth": algo.depth,
            "num_cells": algo.num_cells,
            "gates": algo.gates,
            "activation": algo.activation,
            "stuck_clock": algo.stuck_clock,
            # one 0-d tensor in every cell's actor, set in place by the schedule
            "concentration_scale": torch.tensor(algo.concentration_scale_at(0)),
        }
        self.actor = make_stochastic_actor(self.env, **self.actor_args).to(device)
        self.cells = [self._cell(env, device) for env in envs]
        self.prefixes = ["train/"] + [f"train/{cell_name(e.cfg, self.env.cfg)}/" for e in envs[1:]]
        parameters = dict.fromkeys(p for cell in self.cells for p in cell.loss.parameters())
        self.parameters = list(parameters)  # the actor's once, then each cell's value
        # foreach: the same arithmetic as the per-tensor loop torch picks on CPU, bit for bit, in
        # a few batched kernels instead of ~10 small ones per tensor (docs/speed.md)
        self.optimiser = torch.optim.Adam(self.parameters, lr=algo.lr, foreach=True)
        self.trained_keys = {
            *self.actor.in_keys,
            *self.cells[0].value.in_keys,
            self.env.action_key,
            LOG_PROB,
            VALUE,
            "advantage",
            "value_target",
        }
        self.frames = 0
        self.timers = {"collect": 0.0, "update": 0.0}

    def _cell(self, env: TransportEnv, device: str) -> Cell:
        algo = self.algo
        actor = self.actor
        if env.cfg.n_robots != self.env.cfg.n_robots:
            wrapper = make_stochastic_actor(env, **self.actor_args)
            actor = tie_actor(self.actor, wrapper.to(device))
        value = make_value(
            env,
            algo.depth,
            algo.num_cells,
            centralised=algo.name == "mappo",
            global_state=algo.critic_state,
            activation=algo.activation,
        ).to(device)
        loss = LOSSES[algo.name](
            actor_network=actor,
            critic_network=value,
            clip_epsilon=algo.clip_epsilon,
            clip_value=algo.clip_value,
            entropy_coeff=algo.entropy_coef,
            critic_coeff=algo.critic_coef,
            loss_critic_type="l2",
            normalize_advantage=algo.normalize_advantage,
        )
        loss.set_keys(
            reward=env.reward_key,
            action=env.action_key,
            value=VALUE,
            sample_log_prob=LOG_PROB,
            done=("agents", "done"),
            terminated=("agents", "terminated"),
        )
        loss.make_value_estimator(ValueEstimators.GAE, gamma=algo.gamma, lmbda=algo.gae_lambda)
        return Cell(env, actor, value, loss, EpisodeReturns(env.num_envs, device))

    @property
    def architecture(self) -> dict:
        """What load_actor reads: the actor's arguments, the multiplier as it is now."""
        scale = float(self.actor_args["concentration_scale"])
        return {"kind": "stochastic", **self.actor_args, "concentration_scale": scale}

    @property
    def envs(self) -> list[TransportEnv]:
        return [cell.env for cell in self.cells]

    def start(self) -> None:
        """Build the collectors: their first reset continues a restored env."""
        remaining = self.algo.total_frames - self.frames
        per_batch = self.algo.frames_per_batch
        for cell in self.cells:
            cell.collector = Collector(
                cell.env,
                cell.actor,
                frames_per_batch=per_batch,
                total_frames=max(whole_batches(remaining, per_batch), per_batch),
                device=cell.env.device,
                auto_register_policy_transforms=False,
            )
            cell.batches = iter(cell.collector)

    def done(self) -> bool:
        return self.frames >= self.algo.total_frames

    def step(self) -> dict[str, float]:
        """Collect one batch of every cell and run the PPO epochs on them. Returns ``train/…``
        metrics: the returns of the first cell's episodes, ``train/<name>/…`` of the others'
        (``cell_name``)."""
        algo = self.algo
        tick = time.perf_counter()
        batches = [next(cell.batches) for cell in self.cells]  # each [num_envs, T]
        self.timers["collect"] += time.perf_counter() - tick
        tick = time.perf_counter()
        stats = {}
        for prefix, cell, data in zip(self.prefixes, self.cells, batches):
            cell_stats = cell.returns.update(data)
            stats.update({prefix + k.removeprefix("train/"): v for k, v in cell_stats.items()})
            self.frames += data.numel()
        lr, entropy_coef = algo.schedule(self.frames)
        for group in self.optimiser.param_groups:
            group["lr"] = lr
        flats = []
        for cell, data in zip(self.cells, batches):
            cell.loss.entropy_coeff.fill_(entropy_coef)
            if algo.step_cost or algo.comm_cost:
                data.set(("next", *cell.env.reward_key), shaped_reward(data, cell.env, algo))
            with torch.no_grad():
                cell.loss.value_estimator(
                    data,
                    params=cell.loss.critic_network_params,
                    target_params=cell.loss.target_critic_network_params,
                )
            # only what the loss reads: minibatch indexing then copies a few tensors
            flats.append(data.select(*self.trained_keys).reshape(-1))
        count = flats[0].numel()  # every cell has num_envs x rollout_steps transitions
        size = min(algo.minibatch_size, count)
        sums: dict[str, float] = {}
        steps = terms = 0
        for _ in range(algo.epochs):
            # one gather per cell and epoch; the minibatches are then contiguous slices
            shuffled = [shuffle(flat) for flat in flats]
            for start in range(0, count - size + 1, size):
                total = 0.0
                for cell, batch in zip(self.cells, shuffled):
                    losses = cell.loss(batch[start : start + size])
                    total = total + (
                        losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
                    )
                    for name in ("loss_objective", "loss_critic", "entropy", "kl_approx"):
                        sums[name] = sums.get(name, 0.0) + losses[name].mean().item()
                    terms += 1
                self.optimiser.zero_grad(set_to_none=True)
                total.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(self.parameters, algo.max_grad_norm)
                steps += 1
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + grad_norm.item()
                self.optimiser.step()
        self.timers["update"] += time.perf_counter() - tick
        scale = self.actor_args["concentration_scale"]
        scale.fill_(algo.concentration_scale_at(self.frames))  # for the next batch
        metrics = {
            f"train/{k}": v / max(steps if k == "grad_norm" else terms, 1) for k, v in sums.items()
        }
        metrics.update({"train/lr": lr, "train/entropy_coef": entropy_coef, **stats})
        if algo.concentration_scale != 1 or algo.concentration_scale_end != 1:
            metrics["train/concentration_scale"] = float(scale)
        return metrics

    def summary(self) -> dict[str, float]:
        return {"time/collect_s": self.timers["collect"], "time/update_s": self.timers["update"]}

    def close(self) -> None:
        for cell in self.cells:
            if cell.collector is not None:
                cell.collector.shutdown()

    def state_dict(self) -> dict:
        first, *extra = self.cells
        return {
            "loss": first.loss.state_dict(),
            "optimiser": self.optimiser.state_dict(),
            "returns": first.returns.state_dict(),
            "frames": self.frames,
            "extra_cells": [
                {"loss": cell.loss.state_dict(), "returns": cell.returns.state_dict()}
                for cell in extra
            ],
        }

    def load_state_dict(self, state: dict) -> None:
        first, *extra = self.cells
        first.loss.load_state_dict(state["loss"])
        first.returns.load_state_dict(state["returns"])
        for cell, saved in zip(extra, state.get("extra_cells", []), strict=True):
            cell.loss.load_state_dict(saved["loss"])
            cell.returns.load_state_dict(saved["returns"])
        self.optimiser.load_state_dict(state["optimiser"])
        self.frames = state["frames"]
        self.actor_args["concentration_scale"].fill_(self.algo.concentration_scale_at(self.frames))


def shuffle(flat):
    """``flat`` [T] in a random order (torch's RNG): each tensor gathered by ``index_select``,
    the same values as indexing the tensordict with the permutation (torch's advanced indexing,
    slower on CPU)."""
    order = torch.randperm(flat.numel(), device=flat.device)
    return flat.apply(lambda x: x.index_select(0, order))


def shaped_reward(data, env: TransportEnv, algo: PPOConfig) -> torch.Tensor:
    """The reward the learner trains on: the env's, less ``step_cost`` every step and
    ``comm_cost`` for every send and every listen of the step's robots (the team pays for each).
    A variant without global communication pays nothing: its sends reach no one."""
    reward = data.get(("next", *env.reward_key)) - algo.step_cost
    if algo.comm_cost and env.cfg.global_comm:
        sends = data.get(("next", "agents", "sends")).to(reward.dtype)  # [*B, N, 1]
        listens = data.get(("next", "agents", "listens")).to(reward.dtype)
        events = (sends + listens).sum(-2, keepdim=True)  # [*B, 1, 1], shared by the team
        reward = reward - algo.comm_cost * events
    return reward
