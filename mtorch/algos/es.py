"""Evolution-strategies fine-tuning of the actor on the evaluation objective (``algo.es_iterations``).

MADDPG improves the actor through its critic's gradient, and near the ties between two objects
that gradient is wrong often enough to cost trials (docs/training.md). This phase instead
estimates the gradient of the quantity SPEC §4 evaluates: the mean completion time over trials at
the training cell, a failed trial counted as ``algo.es_failure_time`` seconds. Each iteration
perturbs every actor parameter (not the fixed observation scaling) by ±σε for ``algo.es_pairs``
Gaussian directions ε (antithetic pairs), rolls all 2·pairs perturbed actors on the same
``algo.es_trials`` fresh trials (common random numbers, one batched env), turns their costs into
centred ranks, and hands the resulting gradient estimate to Adam.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from mtorch.envs import TransportConfig, TransportEnv
from mtorch.eval.evaluate import Population, run_trials

TRIAL_SEED = 5_000_000  # ES trial seeds start here: far from the held-out and test seeds


def repeated_trials(
    env_cfg: TransportConfig, trials: int, copies: int, seed: int, device: str = "cpu"
) -> TransportEnv:
    """A batched env of ``copies`` × ``trials`` scenarios: the same ``trials`` initial states
    (drawn with ``seed``) for every copy."""
    drawn = TransportEnv(env_cfg, num_envs=trials, device=device, seed=seed)
    drawn.reset()
    snapshot = drawn.snapshot()
    env = TransportEnv(env_cfg, num_envs=copies * trials, device=device, seed=seed)
    env.restore({"state": torch.cat([snapshot["state"]] * copies), "rng": snapshot["rng"]})
    return env


def trial_costs(result: dict[str, torch.Tensor], failure_time: float) -> torch.Tensor:
    """Completion time per trial (s), ``failure_time`` where a trial failed."""
    failed = torch.full_like(result["completion_time"], failure_time)
    return torch.where(result["success"], result["completion_time"], failed)


def rank_gradient(directions: TensorDictBase, cost: torch.Tensor, sigma: float) -> TensorDictBase:
    """The antithetic ES estimate of the gradient of the cost's centred rank, from ``pairs``
    ``directions`` ε (batch [pairs]) and the costs of θ + σε (first ``pairs``) and θ − σε."""
    pairs = directions.batch_size[0]
    rank = cost.argsort().argsort().float() / (2 * pairs - 1) - 0.5  # centred, in [-½, ½]
    weight = rank[:pairs] - rank[pairs:]  # > 0 where +σε costs more than −σε
    return directions.apply(
        lambda d: torch.tensordot(weight, d, dims=1) / (2 * pairs * sigma), batch_size=[]
    )


class EvolutionStrategies:
    """The ES phase's state (actor parameters, Adam, iteration) and its step; ``state_dict``
    and ``load_state_dict`` make a resumed run continue exactly."""

    def __init__(
        self, actor, algo, env_cfg: TransportConfig, seed: int, device: str = "cpu"
    ) -> None:
        """``env_cfg``: the trials' cell and horizon (those of the held-out evaluation)."""
        self.actor, self.algo, self.env_cfg, self.seed = actor, algo, env_cfg, seed
        self.device = device
        self.network = actor.module[0].module  # what the population perturbs
        self.params = TensorDict.from_module(self.network)  # parameters and buffers
        self.optimiser = torch.optim.Adam(self.network.parameters(), lr=algo.es_lr)
        self.iteration = 0

    def directions(self) -> TensorDictBase:
        """This iteration's ``es_pairs`` Gaussian directions ε, shaped like the network's
        parameters and buffers (batch [pairs]); zero on the buffers."""
        pairs = self.algo.es_pairs
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.iteration)

        def direction(p):  # the observation scaling's constants are buffers, not parameters
            if not isinstance(p, nn.Parameter):
                return torch.zeros((pairs, *p.shape), device=p.device)
            return torch.randn((pairs, *p.shape), generator=generator).to(p.device)

        return self.params.apply(direction, batch_size=[pairs])

    @torch.no_grad()
    def step(self) -> dict[str, float]:
        """One iteration: perturb, roll, rank, update. Returns the population's mean and best
        cost, its trials' mean returns R1 and R2 and success (``train/…``), and the frames
        (scenario steps) it rolled."""
        algo, pairs = self.algo, self.algo.es_pairs
        directions = self.directions()
        centre = self.params.data.expand(pairs)
        population = torch.cat(
            [centre + algo.es_sigma * directions, centre - algo.es_sigma * directions]
        )
        trial_seed = TRIAL_SEED + 1000 * self.seed + self.iteration
        env = repeated_trials(self.env_cfg, algo.es_trials, 2 * pairs, trial_seed, self.device)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            result = run_trials(
                env, Population(self.actor, population, [algo.es_trials] * 2 * pairs)
            )
        cost = trial_costs(result, algo.es_failure_time).view(2 * pairs, -1).mean(-1)
        gradient = rank_gradient(directions, cost, algo.es_sigma)
        for name, p in self.network.named_parameters():
            p.grad = gradient.get(tuple(name.split("."))).clone()
        self.optimiser.step()
        self.iteration += 1
        steps = torch.where(
            result["success"], result["completion_time"] / self.env_cfg.period, self.env_cfg.horizon
        )
        return {
            "es/cost_mean": cost.mean().item(),
            "es/cost_best": cost.min().item(),
            "train/R1": result["r1"].mean().item(),
            "train/R2": result["r2"].mean().item(),
            "train/success": result["success"].float().mean().item(),
            "es/frames": steps.sum().item(),
        }

    def state_dict(self) -> dict:
        return {
            "network": self.network.state_dict(),
            "optimiser": self.optimiser.state_dict(),
            "iteration": self.iteration,
        }

    def load_state_dict(self, state: dict) -> None:
        self.network.load_state_dict(state["network"])
        self.optimiser.load_state_dict(state["optimiser"])
        self.iteration = state["iteration"]
