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
4. the learning rate and the entropy bonus follow linear schedules over the budget.
"""

from __future__ import annotations

import time

import torch
from torchrl.collectors import Collector
from torchrl.objectives import ValueEstimators
from torchrl.objectives.multiagent import IPPOLoss, MAPPOLoss

from mtorch.algos.rollout import EpisodeReturns
from mtorch.config import PPOConfig
from mtorch.envs import TransportEnv
from mtorch.modules.policy import LOG_PROB, VALUE, make_stochastic_actor, make_value

LOSSES = {"mappo": MAPPOLoss, "ippo": IPPOLoss}


class PPO:
    """One PPO run's learner and collector; ``step()`` is one iteration (collect, then update).

    ``state_dict`` / ``load_state_dict`` hold everything but the env (the driver snapshots it)
    and the global torch RNG, so that a resumed run continues exactly.
    """

    def __init__(self, algo: PPOConfig, env: TransportEnv, device: str) -> None:
        self.algo, self.env = algo, env
        self.architecture = {  # what load_actor rebuilds the actor from
            "kind": "stochastic",
            "depth": algo.depth,
            "num_cells": algo.num_cells,
            "gates": algo.gates,
            "activation": algo.activation,
        }
        self.actor = make_stochastic_actor(
            env, algo.depth, algo.num_cells, algo.gates, algo.activation
        ).to(device)
        self.value = make_value(
            env,
            algo.depth,
            algo.num_cells,
            centralised=algo.name == "mappo",
            global_state=algo.critic_state,
            activation=algo.activation,
        ).to(device)
        self.loss = LOSSES[algo.name](
            actor_network=self.actor,
            critic_network=self.value,
            clip_epsilon=algo.clip_epsilon,
            clip_value=algo.clip_value,
            entropy_coeff=algo.entropy_coef,
            critic_coeff=algo.critic_coef,
            loss_critic_type="l2",
            normalize_advantage=algo.normalize_advantage,
        )
        self.loss.set_keys(
            reward=env.reward_key,
            action=env.action_key,
            value=VALUE,
            sample_log_prob=LOG_PROB,
            done=("agents", "done"),
            terminated=("agents", "terminated"),
        )
        self.loss.make_value_estimator(ValueEstimators.GAE, gamma=algo.gamma, lmbda=algo.gae_lambda)
        self.optimiser = torch.optim.Adam(self.loss.parameters(), lr=algo.lr)
        self.trained_keys = {
            *self.actor.in_keys,
            *self.value.in_keys,
            env.action_key,
            LOG_PROB,
            VALUE,
            "advantage",
            "value_target",
        }
        self.returns = EpisodeReturns(env.num_envs, device)
        self.frames = 0
        self.timers = {"collect": 0.0, "update": 0.0}
        self.collector = None  # built by start(), after the env may have been restored

    def start(self) -> None:
        """Build the collector: its first reset continues a restored env."""
        remaining = self.algo.total_frames - self.frames
        self.collector = Collector(
            self.env,
            self.actor,
            frames_per_batch=self.algo.frames_per_batch,
            total_frames=max(remaining, self.algo.frames_per_batch),
            device=self.env.device,
            auto_register_policy_transforms=False,
        )
        self._batches = iter(self.collector)

    def done(self) -> bool:
        return self.frames >= self.algo.total_frames

    def step(self) -> dict[str, float]:
        """Collect one batch and run the PPO epochs on it. Returns ``train/…`` metrics."""
        algo = self.algo
        tick = time.perf_counter()
        data = next(self._batches)  # [num_envs, T]
        self.timers["collect"] += time.perf_counter() - tick
        tick = time.perf_counter()
        stats = self.returns.update(data)
        self.frames += data.numel()
        lr, entropy_coef = algo.schedule(self.frames)
        for group in self.optimiser.param_groups:
            group["lr"] = lr
        self.loss.entropy_coeff.fill_(entropy_coef)

        with torch.no_grad():
            self.loss.value_estimator(
                data,
                params=self.loss.critic_network_params,
                target_params=self.loss.target_critic_network_params,
            )
        # only what the loss reads: minibatch indexing then copies a few tensors, not the env's
        flat = data.select(*self.trained_keys).reshape(-1)
        size = min(algo.minibatch_size, flat.numel())
        sums: dict[str, float] = {}
        steps = 0
        for _ in range(algo.epochs):
            order = torch.randperm(flat.numel(), device=flat.device)
            for start in range(0, flat.numel() - size + 1, size):
                losses = self.loss(flat[order[start : start + size]])
                total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
                self.optimiser.zero_grad(set_to_none=True)
                total.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(
                    self.loss.parameters(), algo.max_grad_norm
                )
                steps += 1
                for name in ("loss_objective", "loss_critic", "entropy", "kl_approx"):
                    sums[name] = sums.get(name, 0.0) + losses[name].mean().item()
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + grad_norm.item()
                self.optimiser.step()
        self.timers["update"] += time.perf_counter() - tick
        metrics = {f"train/{k}": v / max(steps, 1) for k, v in sums.items()}
        metrics.update({"train/lr": lr, "train/entropy_coef": entropy_coef, **stats})
        return metrics

    def summary(self) -> dict[str, float]:
        return {"time/collect_s": self.timers["collect"], "time/update_s": self.timers["update"]}

    def close(self) -> None:
        if self.collector is not None:
            self.collector.shutdown()

    def state_dict(self) -> dict:
        return {
            "loss": self.loss.state_dict(),
            "optimiser": self.optimiser.state_dict(),
            "returns": self.returns.state_dict(),
            "frames": self.frames,
        }

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optimiser.load_state_dict(state["optimiser"])
        self.returns.load_state_dict(state["returns"])
        self.frames = state["frames"]
