"""Warm start of the learned actor by behaviour cloning a hand-set policy (``algo.warm_start``).

The hand-set action already solves every cell of both grids, so it is a sanity floor for the
learned policy and a starting point that spares MADDPG the search for the mechanism. Its
transitions also pre-fill the replay buffer, so the critic first learns the value of a good policy.
The same warm start serves every ablation, so they stay comparable: the hand-set action reads the
environment state, and an ablation whose observation lacks the priorities (No-com, No-dynamics)
learns the closest imitation its observation allows.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector

from mtorch.config import AlgoConfig
from mtorch.envs import TransportConfig, TransportEnv
from mtorch.modules.scripted import SCRIPTED

# tanh reaches the ends of the actor's range only at infinity: aim just inside them
_TARGET_MARGIN = 0.05


def clamp_target(action: torch.Tensor, action_margin: float) -> torch.Tensor:
    """A hand-set action moved just inside the range [−m, 1 + m] of an actor with
    ``action_margin`` m, where its tanh can reach it; with m ≥ 0.05 the action is unchanged."""
    inside = max(_TARGET_MARGIN - action_margin, 0.0)
    return action.clamp(inside, 1 - inside)


def clone_expert(
    actor,
    env_cfg: TransportConfig,
    algo: AlgoConfig,
    device: str,
    seed: int,
    to_buffer,
    epochs: int = 20,
) -> dict[str, float]:
    """Roll the hand-set policy ``algo.expert`` for ``algo.warm_start_frames`` frames, hand its
    batches to ``to_buffer``, and fit ``actor`` to its actions by mean squared error.
    Returns the final cloning loss as ``{"warm_start/mse": ...}``."""
    env = TransportEnv(env_cfg, num_envs=algo.num_envs, device=device, seed=seed)
    collector = Collector(
        env,
        SCRIPTED[algo.expert](env_cfg.n_neighbours),
        frames_per_batch=algo.frames_per_batch,
        total_frames=algo.warm_start_frames,
        device=device,
        auto_register_policy_transforms=False,
        trust_policy=True,  # a scripted policy has no parameters to say its device
    )
    observations, actions = [], []
    for data in collector:
        data.set(("agents", "expert_action"), data.get(env.action_key))
        to_buffer(data)
        observations.append(
            data.get(("agents", "observation")).reshape(
                -1, *data.get(("agents", "observation")).shape[-2:]
            )
        )
        actions.append(data.get(env.action_key).reshape(-1, *data.get(env.action_key).shape[-2:]))
    collector.shutdown()
    obs = torch.cat(observations)  # [F, N, obs_dim]
    target = clamp_target(torch.cat(actions), algo.action_margin)  # [F, N, K + 2]

    params = [p for p in actor.parameters() if p.requires_grad]
    optimiser = torch.optim.Adam(params, lr=1e-3)

    batch = min(algo.batch_size, obs.shape[0])
    mse = torch.tensor(float("nan"))
    for _ in range(epochs):
        order = torch.randperm(obs.shape[0], device=obs.device)
        for start in range(0, obs.shape[0] - batch + 1, batch):
            index = order[start : start + batch]
            td = TensorDict({("agents", "observation"): obs[index]}, batch_size=[batch])
            mse = torch.nn.functional.mse_loss(actor(td).get(env.action_key), target[index])
            optimiser.zero_grad(set_to_none=True)
            mse.backward()
            optimiser.step()
    return {"warm_start/mse": mse.item()}
