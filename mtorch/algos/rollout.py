"""What every on-line algorithm's collection shares: the returns of the episodes that end in a
collected batch, and the collector's frame budget."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase


class EpisodeReturns:
    """Running R1 and R2 of each scenario across collected batches, and the mean R1, R2,
    delivered fraction and success of the episodes that end in a batch; and how often robots
    communicate in it."""

    def __init__(self, num_envs: int, device) -> None:
        self.sums = torch.zeros(num_envs, 2, device=device)  # running R1, R2

    def update(self, data: TensorDictBase) -> dict[str, float]:
        """``data`` [num_envs, T]; returns ``train/sends`` and ``train/listens`` (the fraction
        of the batch's robot-periods with d_i = 1, σ_i = 1), and ``train/R1`` etc. and
        ``train/episodes`` (the number that ended) when any ended."""
        talk = {
            f"train/{name}": data.get(("next", "agents", name)).float().mean().item()
            for name in ("sends", "listens")
        }
        r1 = data.get(("next", "info", "r1")).squeeze(-1)  # [B, T]
        r2 = data.get(("next", "info", "r2")).squeeze(-1)
        done = data.get(("next", "done")).squeeze(-1)
        terminated = data.get(("next", "terminated")).squeeze(-1)
        delivered = data.get(("next", "objects", "delivered")).squeeze(-1).float().mean(-1)
        # running sums along T: the return so far of each step's episode, reset after each end
        steps = torch.stack([r1, r2], -1)  # [B, T, 2]
        ended = {"R1": [], "R2": [], "delivered": [], "success": []}
        for t in range(done.shape[1]):  # over the steps of the batch, vectorised over scenarios
            self.sums += steps[:, t]
            finished = done[:, t]
            if finished.any():
                ended["R1"].append(self.sums[finished, 0])
                ended["R2"].append(self.sums[finished, 1])
                ended["delivered"].append(delivered[finished, t])
                ended["success"].append(terminated[finished, t].float())
                self.sums[finished] = 0.0
        if not ended["R1"]:
            return talk
        stats = {f"train/{k}": torch.cat(v).mean().item() for k, v in ended.items()}
        stats["train/episodes"] = float(sum(len(v) for v in ended["R1"]))
        return {**stats, **talk}

    def state_dict(self) -> dict:
        return {"sums": self.sums.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.sums.copy_(state["sums"])


def whole_batches(frames: int, frames_per_batch: int) -> int:
    """``frames`` rounded up to whole collected batches, as torchrl's collector rounds them
    itself (with a warning) when it is given a partial last batch."""
    return -(-max(frames, 0) // frames_per_batch) * frames_per_batch
