"""Evaluation protocol of SPEC §4: trials of a method in a cell, and the grids of cells.

A cell's trials start from the initial states that an env of ``trials`` scenarios seeded with
``cfg.seed`` draws, the same for every method. :func:`evaluate` runs them batched: one env holds
every cell of one method that shares (N, M) — P only changes the draw of the masses — for every
training seed, as blocks of ``trials`` scenarios, each block starting from its cell's draw and
acted on by its seed's policy (:class:`BlockPolicy`). The rows equal those of one env per cell
and seed (tested), at a fraction of the cost: a step of 100 scenarios is mostly fixed overhead.
"""

from __future__ import annotations

import collections
import contextlib
import copy
import dataclasses
import functools
import hashlib
import math
import multiprocessing
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor
from tqdm import tqdm

from mtorch.config import EvalConfig, MethodConfig
from mtorch.envs import TransportConfig, TransportEnv, advance
from mtorch.modules import check_method, checkpoint_path, make_policy, read_checkpoint
from mtorch.modules.actor import ObservationScale

COLUMNS = [
    *("grid", "N", "M", "P", "method", "seed", "action", "trials"),
    *("SR", "TT", "t_a", "wait", "switches", "wall_s"),
]
"""``wait`` (s) and ``switches``: per robot, over the successful trials (:func:`run_trials`).
``wall_s``: the wall time of the batched runs that evaluated this row's (N, M), every method,
seed and P of it together (:func:`plan`); the same for every row of an (N, M)."""
EXPLORATION = {"mean": ExplorationType.DETERMINISTIC, "sample": ExplorationType.RANDOM}
"""torchrl's exploration type for each ``EvalConfig.action``."""
SCRIPTED_ACTION = "scripted"
"""The ``action`` column of a scripted method's rows: it acts by its rule, mean and sample alike."""


MIN_BATCH = 16
"""``run_trials(shrink=True)`` never shrinks the batch below this many trials (tiny matrix
products may take another, not bit-identical, kernel)."""
CLOCKS = ("stuck_time", "steps")
"""Entries of the env state that count time and never feed back into the rest of the state."""
FIXED_EVERY = 8
"""``run_trials(stop_fixed=True)`` compares two consecutive steps once every this many."""


@torch.no_grad()
def run_trials(
    env: TransportEnv,
    policy: TensorDictModuleBase,
    shrink: bool = False,
    stop_fixed: bool = False,
) -> dict[str, torch.Tensor]:
    """Roll ``policy`` from a fresh reset until every trial is done or the horizon is reached.

    Returns per trial ([num_envs] each): ``success`` (bool), ``completion_time`` (s, NaN where
    not every object was delivered), ``parallel_time`` (s during which two or more objects
    moved at once, up to completion), the episode's returns ``r1`` and ``r2`` (SPEC §2), and
    two diagnostics per robot, up to completion (NaN where the trial failed): ``wait_time`` (s at
    a selected object that did not move: waiting for help) and ``switches`` (changes of
    selection away from an object that is still undelivered: the chattering of the study's
    claim 4).

    Both options need a :class:`BlockPolicy` (its ``droppable`` rows, those whose policy draws
    nothing, and ``keep``) and leave the results bit for bit the same. With ``shrink``, done
    droppable trials leave the batch: whenever at most half of it would stay (and at least
    ``MIN_BATCH`` trials), the env is rebuilt on the state of the rows that stay and
    ``policy.keep(rows)`` is told, so the cost follows the trials still running. With
    ``stop_fixed``, a droppable trial whose env state but for its clocks, and whose policy
    inputs and memory, are bit for bit those of one step before is at a fixed point: nothing
    will move again, so it fails, and it is done at once (it would add zero to its times and
    returns).
    """
    period = env.cfg.period
    td = env.reset()
    finished = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
    success = torch.zeros_like(finished)
    completion = torch.full((env.num_envs,), math.nan, device=env.device)
    parallel = torch.zeros(env.num_envs, device=env.device)
    returns = torch.zeros(2, env.num_envs, device=env.device)
    waiting = torch.zeros(env.num_envs, device=env.device)
    switches = torch.zeros(env.num_envs, device=env.device)
    selection = None  # [rows, N]: the selection of the step before (at reset it is arbitrary)
    rows = torch.arange(env.num_envs, device=env.device)  # the trial in each row of the batch
    earlier = None  # with stop_fixed: what the future depends on, one step before
    if shrink or stop_fixed:
        droppable = policy.droppable(env.device)
    for step in range(env.cfg.horizon):
        td = env.step(policy(td))
        after = td.get("next")
        was_finished = finished[rows]
        moving = (after.get(("info", "n_moving")).squeeze(-1) >= 2) & ~was_finished
        parallel[rows] += moving * period
        rewards = torch.stack([after.get(("info", "r1")), after.get(("info", "r2"))])[..., 0]
        returns[:, rows] += rewards * ~was_finished
        stuck = after.get(("agents", "stuck_time")).squeeze(-1) > 0
        waiting[rows] += stuck.float().mean(-1) * period * ~was_finished
        now_selected = after.get(("agents", "selection")).squeeze(-1)
        if selection is not None:
            delivered = after.get(("objects", "delivered")).squeeze(-1)
            switched = (now_selected != selection) & ~delivered.gather(1, selection)
            switches[rows] += switched.float().mean(-1) * ~was_finished
        selection = now_selected
        delivered_now = after.get("terminated").squeeze(-1) & ~was_finished
        completion[rows] = torch.where(delivered_now, (step + 1) * period, completion[rows])
        success[rows] |= delivered_now
        finished[rows] |= after.get("done").squeeze(-1)
        if finished.all():
            break
        td = advance(env, td)
        if stop_fixed and step % FIXED_EVERY <= 1:
            now = _closed_state(env, td, policy)
            if earlier is not None:
                finished[rows] |= _same_rows(now, earlier) & droppable
                if finished.all():
                    break
            earlier = now if step % FIXED_EVERY == 0 else None
        if shrink:
            stay = ~finished[rows] | ~droppable
            if MIN_BATCH <= stay.sum() <= len(rows) // 2:
                env, td = _keep_running(env, td, stay)
                policy.keep(stay)
                rows, droppable, selection = rows[stay], droppable[stay], selection[stay]
                earlier = None if earlier is None else earlier[stay]
    return {
        "success": success,
        "completion_time": completion,
        "parallel_time": parallel,
        "r1": returns[0],
        "r2": returns[1],
        "wait_time": waiting.where(success, math.nan),
        "switches": switches.where(success, math.nan),
    }


def _closed_state(
    env: TransportEnv, td: TensorDictBase, policy: TensorDictModuleBase
) -> TensorDictBase:
    """Everything the rest of a rollout depends on, per trial: the env state but its clocks,
    and the entries of the next step's input ``td`` that the policy reads or writes."""
    state = env.snapshot()["state"].exclude(*CLOCKS)
    keys = [k for k in dict.fromkeys([*policy.in_keys, *policy.out_keys]) if k in td.keys(True)]
    return state.update(td.select(*keys).clone().flatten_keys("/"))


def _same_rows(a: TensorDictBase, b: TensorDictBase) -> torch.Tensor:
    """[batch] bool: every entry of ``a`` and ``b`` equal in that row."""
    same = torch.ones(a.batch_size, dtype=torch.bool, device=a.device)
    for key, value in a.items(True, True):
        same &= (value == b.get(key)).reshape(len(same), -1).all(-1)
    return same


def _keep_running(
    env: TransportEnv, td: TensorDictBase, running: torch.Tensor
) -> tuple[TransportEnv, TensorDictBase]:
    """An env that continues the ``running`` scenarios of ``env`` exactly (bool [batch]), and
    their rows of the next step's input ``td`` (policy memory included)."""
    snapshot = env.snapshot()
    kept = TransportEnv(env.cfg, num_envs=int(running.sum()), device=env.device)
    kept.restore({"state": snapshot["state"][running], "rng": snapshot["rng"]})
    return kept, td[running]


SUMMARIZED = {
    "TT": "completion_time",
    "t_a": "parallel_time",
    "wait": "wait_time",
    "switches": "switches",
}
"""The result columns that :func:`summarize` averages over the successful trials, and the
per-trial outcome of each."""


def summarize(trials: dict[str, torch.Tensor]) -> dict[str, float]:
    """SR; TT, t_a, the wait per robot (s) and the switches per robot over the successful trials
    (NaN where none succeeded)."""
    success = trials["success"]
    summary = {"SR": success.float().mean().item()}
    for name, key in SUMMARIZED.items():
        summary[name] = trials[key][success].mean().item() if success.any() else math.nan
    return summary


def evaluate_cell(
    env_cfg: TransportConfig,
    method: MethodConfig,
    trials: int,
    seed: int,
    policy: TensorDictModuleBase,
    device: str = "cpu",
) -> dict[str, float]:
    """SR, TT and t_a of ``policy`` (acting as ``method``) over ``trials`` trials of one cell."""
    return summarize(cell_trials(env_cfg, method, trials, seed, policy, device))


def cell_trials(
    env_cfg: TransportConfig,
    method: MethodConfig,
    trials: int,
    seed: int,
    policy: TensorDictModuleBase,
    device: str = "cpu",
) -> dict[str, torch.Tensor]:
    """``run_trials`` of ``policy`` (acting as ``method``) over ``trials`` trials of one cell."""
    env = TransportEnv(method.env_config(env_cfg), num_envs=trials, device=device, seed=seed)
    return run_trials(env, policy)


# --------------------------------------------------------------------------------------------
# Batched evaluation of the grids
# --------------------------------------------------------------------------------------------


class BlockPolicy(TensorDictModuleBase):
    """Policy ``policies[b]`` acts in scenarios [b·T, (b+1)·T) of a batch of len(policies)·T.

    Consecutive blocks of one policy object act in one call (a policy that draws nothing acts
    on each scenario alone, whatever the batch). ``streams[b]``, when given, is the RNG stream
    that block ``b``'s sampled actions draw from (:class:`RNGStream`); such blocks act one by
    one, so a block's draws do not depend on the others. Rows of blocks that draw nothing (no
    stream, no ``generator``) may leave the batch: :meth:`droppable` and :meth:`keep`.
    """

    def __init__(
        self,
        policies: list[TensorDictModuleBase],
        trials: int,
        streams: list[RNGStream | None] | None = None,
    ) -> None:
        super().__init__()
        streams = streams or [None] * len(policies)
        self.runs: list[tuple[slice, TensorDictModuleBase, RNGStream | None]] = []
        for b, (policy, stream) in enumerate(zip(policies, streams, strict=True)):
            last = self.runs[-1] if self.runs else None
            if last is not None and last[1] is policy and stream is None and last[2] is None:
                self.runs[-1] = (slice(last[0].start, (b + 1) * trials), policy, None)
            else:
                self.runs.append((slice(b * trials, (b + 1) * trials), policy, stream))
        self.blocks = torch.nn.ModuleList(dict.fromkeys(policies))  # each module once
        self.in_keys = sorted({k for p in policies for k in p.in_keys}, key=str)
        self.out_keys = sorted({k for p in policies for k in p.out_keys}, key=str)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if len(self.runs) == 1 and self.runs[0][2] is None:
            return self.runs[0][1](td)
        parts = []
        for index, policy, stream in self.runs:
            with stream if stream is not None else contextlib.nullcontext():
                parts.append(policy(td[index]))
        for key in self.out_keys:  # the action, and each policy's memory and intermediates
            values = [part.get(key, None) for part in parts]
            shapes = {value.shape[1:] for value in values if value is not None}
            if len(shapes) != 1:  # only another architecture's intermediates differ in shape
                continue
            like = next(value for value in values if value is not None)
            values = [  # zeros in the rows of policies that do not write this key
                like.new_zeros((len(part), *like.shape[1:])) if value is None else value
                for part, value in zip(parts, values, strict=True)
            ]
            td.set(key, torch.cat(values))
        return td

    @staticmethod
    def _draws(policy: TensorDictModuleBase, stream: RNGStream | None) -> bool:
        return stream is not None or getattr(policy, "generator", None) is not None

    def droppable(self, device: torch.device | str = "cpu") -> torch.Tensor:
        """[batch] bool: rows whose policy draws nothing, so they may leave the batch (the
        sequence of a policy's draws would change with its number of rows)."""
        flags = [
            torch.full((index.stop - index.start,), not self._draws(policy, stream))
            for index, policy, stream in self.runs
        ]
        return torch.cat(flags).to(device)

    def keep(self, rows: torch.Tensor) -> None:
        """Only the ``rows`` (bool, [batch]) of the batch remain, in order (and a policy with a
        ``keep`` of its own, a :class:`Population`, is told which of its rows)."""
        runs, start = [], 0
        for index, policy, stream in self.runs:
            count = int(rows[index].sum())
            if count:
                if hasattr(policy, "keep"):
                    policy.keep(rows[index])
                runs.append((slice(start, start + count), policy, stream))
                start += count
        self.runs = runs


class Population(TensorDictModuleBase):
    """Parameter sets of one actor's network (a TensorDict of batch [S]: the training seeds of a
    learned method, or ES's perturbed actors) acting as one call on consecutive row groups of a
    batch, ``counts[s]`` rows for set ``s``: each layer of the network is one batched product
    over the sets (each group padded to the largest), then ``actor``'s distribution head maps
    every row to its action. Equal, bit for bit, to each actor on its own rows (tested), at the
    per-call cost of one actor. The network must be the shipped actors' (:func:`mlp_layers`):
    their products are those ``torch.vmap`` runs, without the swap of each set's parameters
    into the module that costs vmap more than the products at a few hundred scenarios.
    """

    def __init__(
        self, actor: TensorDictModuleBase, params: TensorDictBase, counts: list[int]
    ) -> None:
        super().__init__()
        network = actor.module[0].module  # o_i -> distribution parameters
        layers = mlp_layers(network)
        if layers is None:
            raise ValueError(
                f"Population: the actor's network {network.__class__.__name__} is not an "
                "ObservationScale followed by a shared, decentralised MultiAgentMLP"
            )
        self.obs_key, self.param_key = actor.module[0].in_keys[0], actor.module[0].out_keys[0]
        self.head = copy.copy(actor.module[1])  # distribution parameters -> action, and
        self.head.return_log_prob = False  # not its log-probability, which only training reads
        # views of params [S, ...], so that the sets' in-place changes are seen
        self.shift, self.scale = (
            params.get(("0", key))[:, None, None] for key in ("shift", "scale")
        )
        weights = params.get(("1", "params"))
        self.layers = [  # x [S, rows·N, D] -> bias [S, 1, P] + x @ weight.T [S, D, P]
            functools.partial(
                torch.baddbmm,
                weights.get((layer, "bias")).unsqueeze(1),
                batch2=weights.get((layer, "weight")).transpose(1, 2),
            )
            if isinstance(layer, str)
            else layer
            for layer in layers
        ]
        self.counts = list(counts)
        self.in_keys = list(actor.in_keys)
        self.out_keys = [k for k in actor.out_keys if k in [self.param_key, *self.head.out_keys]]

    @classmethod
    def of_actors(cls, actors: list[TensorDictModuleBase], counts: list[int]) -> Population:
        """The networks' parameters of ``actors`` (one architecture, :meth:`fits`) stacked."""
        params = torch.stack([TensorDict.from_module(a.module[0].module) for a in actors])
        return cls(actors[0], params, counts)

    @staticmethod
    def fits(actors: list[TensorDictModuleBase]) -> bool:
        """Whether ``actors`` are torchrl ProbabilisticActors of one architecture and head,
        whose network reads one key (the observation) and writes the head's parameters."""
        if not all(isinstance(a, ProbabilisticActor) and len(a.module) == 2 for a in actors):
            return False
        first = actors[0]
        nets = [TensorDict.from_module(a.module[0].module) for a in actors]
        heads = [(a.module[1].distribution_class, a.module[1].distribution_kwargs) for a in actors]
        return (
            len(first.module[0].in_keys) == 1
            and mlp_layers(first.module[0].module) is not None
            and all(a.module[0].in_keys == first.module[0].in_keys for a in actors)
            and all(a.module[0].out_keys == first.module[0].out_keys for a in actors)
            and all(_same_structure(net, nets[0]) for net in nets)
            and all(_same_value(head, heads[0]) for head in heads)
        )

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        obs, top = td.get(self.obs_key), max(self.counts)
        if min(self.counts) == top:  # equal groups: a view, no padding
            padded = obs.unflatten(0, (len(self.counts), top))
        else:
            padded = torch.stack(
                [
                    torch.cat([g, g.new_zeros(top - len(g), *g.shape[1:])])
                    for g in obs.split(self.counts)
                ]
            )

        x = ((padded - self.shift) * self.scale).flatten(1, -2)  # [S, top·N, D]
        for layer in self.layers:
            x = layer(x)
        out = x.unflatten(1, padded.shape[1:-1])  # [S, top, N, P]
        td.set(self.param_key, torch.cat([o[:n] for o, n in zip(out, self.counts, strict=True)]))
        return self.head(td)

    def keep(self, rows: torch.Tensor) -> None:
        """Only the ``rows`` (bool, [sum(counts)]) remain, in order."""
        self.counts = [int(r.sum()) for r in rows.split(self.counts)]


def mlp_layers(network: torch.nn.Module) -> list[str | torch.nn.Module] | None:
    """The layers of ``network`` when it is an :class:`ObservationScale` followed by a shared,
    decentralised MultiAgentMLP of biased Linear layers and parameter-free activations (the
    network of every shipped actor): each Linear as the key of its parameters in the MLP's,
    each activation as itself. None for any other network."""
    if not (
        isinstance(network, torch.nn.Sequential)
        and len(network) == 2
        and isinstance(network[0], ObservationScale)
        and isinstance(network[1], MultiAgentMLP)
        and network[1].share_params
        and not network[1].centralized
    ):
        return None
    layers = []
    for index, module in enumerate(network[1].get_stateful_net()):  # a copy: the layers' kinds
        if isinstance(module, torch.nn.Linear) and module.bias is not None:
            layers.append(str(index))
        elif next(module.parameters(), None) is None:
            layers.append(module)
        else:
            return None
    return layers


def _same_structure(a: TensorDictBase, b: TensorDictBase) -> bool:
    keys = set(a.keys(True, True))
    return keys == set(b.keys(True, True)) and all(a.get(k).shape == b.get(k).shape for k in keys)


def _same_value(a, b) -> bool:
    """Equality of plain data that may hold tensors (a distribution's kwargs)."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_value(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return len(a) == len(b) and all(_same_value(x, y) for x, y in zip(a, b))
    return a == b


class RNGStream:
    """A private stream of torch's global RNG on ``device`` (which torch.distributions draw
    from): inside ``with stream:`` the global generator continues this stream; outside it
    continues its own."""

    def __init__(self, seed: int, device: str | torch.device = "cpu") -> None:
        self.device = torch.device(device)
        self.state = torch.Generator(device=self.device).manual_seed(seed).get_state()

    def _get(self) -> torch.Tensor:
        if self.device.type == "cuda":
            return torch.cuda.get_rng_state(self.device)
        return torch.get_rng_state()

    def _set(self, state: torch.Tensor) -> None:
        if self.device.type == "cuda":
            torch.cuda.set_rng_state(state, self.device)
        else:
            torch.set_rng_state(state)

    def __enter__(self) -> None:
        self._outer = self._get()
        self._set(self.state)

    def __exit__(self, *exc) -> None:
        self.state = self._get()
        self._set(self._outer)


def stream_seed(*parts) -> int:
    """A seed from ``parts`` (ints, floats, None) that is the same in every process."""
    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:8], "little") >> 1


@dataclass(frozen=True)
class Batch:
    """One batched rollout at (``n``, ``m``): the methods ``names``, which act in the same env
    variant, each over the P values ``probs`` and its training seeds (``seeds[i]``; (None,) for
    a scripted method). Its blocks of ``trials`` scenarios run in the order of :attr:`blocks`."""

    names: tuple[str, ...]
    n: int
    m: int
    probs: tuple[float, ...]
    seeds: tuple[tuple[int | None, ...], ...]

    @property
    def blocks(self) -> list[tuple[str, int | None, float]]:
        """(method, training seed, P) of each block, in order."""
        return [
            (name, seed, p)
            for name, seeds in zip(self.names, self.seeds, strict=True)
            for seed in seeds
            for p in self.probs
        ]

    def cost(self, trials: int) -> float:
        """Rough relative run time: a fixed cost per step, plus one growing with the batch."""
        return 1.0 + len(self.blocks) * trials * self.n * self.m / 5_000


def plan(cfg: EvalConfig, seeds: dict[str, list[int | None]]) -> list[Batch]:
    """The batches that cover every (cell, method, seed) of ``cfg``: one per (N, M) and env
    variant (methods whose ``env_config`` is the same share one), over the distinct P values of
    every grid's cells at that (N, M), in order of appearance."""
    probs: dict[tuple[int, int], list[float]] = {}
    for grid in cfg.grids.values():
        for n, m, p in grid.cells():
            if p not in probs.setdefault((n, m), []):
                probs[(n, m)].append(p)
    variants: list[tuple[TransportConfig, list[str]]] = []
    for name in dict.fromkeys(cfg.methods):
        variant = cfg.method_defs[name].env_config(cfg.env)
        group = next((names for v, names in variants if v == variant), None)
        if group is None:
            variants.append((variant, [name]))
        else:
            group.append(name)
    return [
        Batch(tuple(names), n, m, tuple(ps), tuple(tuple(seeds[name]) for name in names))
        for (n, m), ps in probs.items()
        for _, names in variants
    ]


def find_checkpoints(cfg: EvalConfig) -> dict[str, list[int | None]]:
    """The training seeds evaluated for each method: ``[None]`` for a scripted one; for a
    learned one, those of ``cfg.train_seeds`` whose checkpoint exists (printed, with the
    missing ones). Every found checkpoint is read (``weights_only=True``) and checked against
    its method and the env's observation layout before any work; a method with no checkpoint
    at all is a FileNotFoundError naming the files looked for."""
    from mtorch.modules.actor import check_signature

    seeds: dict[str, list[int | None]] = {}
    for name in dict.fromkeys(cfg.methods):
        method = cfg.method_defs[name]
        if method.policy != "learned":
            seeds[name] = [None]
            continue
        paths = {
            s: checkpoint_path(cfg.checkpoint_dir, name, s, cfg.run_checkpoint)
            for s in cfg.train_seeds
        }
        found = [s for s, path in paths.items() if path.is_file()]
        missing = [str(path) for path in paths.values() if not path.is_file()]
        if not found:
            raise FileNotFoundError(
                f"{name}: no actor checkpoint for train_seeds={list(cfg.train_seeds)} in "
                f"{cfg.checkpoint_dir}; looked for {', '.join(missing)} (and for run dirs' "
                f"{name}/seed<k>/checkpoints/{cfg.run_checkpoint}.pt). Train them with mtorch-train, or point "
                "checkpoint_dir=... at a folder of runs (outputs/train/<algo>)"
            )
        for s in found:
            saved = read_checkpoint(paths[s])
            check_method(saved, name, method, paths[s], cfg.allow_method_mismatch, cfg.method_defs)
            check_signature(saved.get("signature", {}), method.env_config(cfg.env), paths[s])
        note = f"; missing: {', '.join(missing)}" if missing else ""
        print(f"{name}: evaluating training seeds {found} from {cfg.checkpoint_dir}{note}")
        seeds[name] = found
    return seeds


def action_labels(cfg: EvalConfig, seeds: dict[str, list[int | None]]) -> dict[tuple, str]:
    """How each learned (method, training seed) of ``seeds`` acts, as its rows' ``action``:
    ``cfg.action_label``, except that sampled actions with no ``concentration_scale`` given
    act at each checkpoint's own factor (its training's, or the one ``python -m
    mtorch.eval.select`` chose), named where it is not 1 (``sample x10``)."""
    labels = {}
    for name, found in seeds.items():
        if cfg.method_defs[name].policy != "learned":
            continue
        for seed in found:
            labels[(name, seed)] = cfg.action_label
            if cfg.action == "sample" and cfg.concentration_scale is None:
                path = checkpoint_path(cfg.checkpoint_dir, name, seed, cfg.run_checkpoint)
                own = read_checkpoint(path).get("architecture", {}).get("concentration_scale", 1)
                if own != 1:
                    labels[(name, seed)] = f"sample x{own:g}"
    return labels


def evaluate(
    cfg: EvalConfig, output_dir: str | Path | None = None, seeds: dict | None = None
) -> pd.DataFrame:
    """Every method of ``cfg.methods`` in every cell of every grid; one row per cell x method x
    training seed (scripted methods have no seed), in that order, computed as the batches of
    :func:`plan` by ``cfg.jobs`` processes. Writes the tables into ``output_dir``. ``seeds``:
    :func:`find_checkpoints`' answer where the caller has it already."""
    if seeds is None:  # a missing or mismatched checkpoint fails before any work
        seeds = find_checkpoints(cfg)
    batches = sorted(plan(cfg, seeds), key=lambda b: -b.cost(cfg.trials))  # longest first
    run = functools.partial(_run_batch, cfg)
    progress = functools.partial(tqdm, total=len(batches), desc="eval", unit="batch", leave=False)
    trials: dict[tuple, dict[str, np.ndarray]] = {}
    walls: dict[tuple[int, int], float] = {}

    def collect(batch: Batch, done: tuple[dict, float]) -> None:
        trials.update(done[0])
        walls[(batch.n, batch.m)] = walls.get((batch.n, batch.m), 0.0) + done[1]

    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        if cfg.jobs > 1 and len(batches) > 1:
            _run_with_workers(batches, run, collect, min(cfg.jobs, len(batches)) - 1, cfg, progress)
        else:
            for batch in progress(batches):
                collect(batch, run(batch))
    finally:
        torch.set_num_threads(threads)

    labels = action_labels(cfg, seeds)
    rows, per_trial = [], []
    for grid, spec in cfg.grids.items():
        for n, m, p in spec.cells():
            for name in cfg.methods:
                for seed in seeds[name]:
                    cell = {
                        k: torch.from_numpy(v) for k, v in trials[(name, n, m, p, seed)].items()
                    }
                    key = {"grid": grid, "N": n, "M": m, "P": p, "method": name, "seed": seed}
                    action = labels.get((name, seed), SCRIPTED_ACTION)
                    outcome = {"trials": cfg.trials, **summarize(cell), "wall_s": walls[(n, m)]}
                    rows.append({**key, "action": action, **outcome})
                    if cfg.per_trial:
                        table = pd.DataFrame({k: v.numpy() for k, v in cell.items()})
                        table.insert(0, "trial", range(cfg.trials))
                        per_trial.append(
                            table.assign(**key, action=action)[[*key, "action", *table.columns]]
                        )
    results = pd.DataFrame(rows, columns=COLUMNS).astype({"seed": "Int64"})
    if output_dir is not None:
        from mtorch.eval.tables import write_results, write_trials

        write_results(results, Path(output_dir))
        if cfg.per_trial:
            write_trials(pd.concat(per_trial, ignore_index=True), Path(output_dir))
    return results


def _run_with_workers(batches: list[Batch], run, collect, workers: int, cfg: EvalConfig, progress):
    """Run ``batches`` (longest first) on this process and ``workers`` spawned ones: each takes
    the next batch when it is free, so this process computes while the others start up."""
    queue, lock, submitted = collections.deque(batches), threading.Lock(), []
    bar = progress()
    context = multiprocessing.get_context("spawn")  # fork is unsafe once torch has threads
    with ProcessPoolExecutor(
        workers, mp_context=context, initializer=torch.set_num_threads, initargs=(cfg.threads,)
    ) as pool:

        def feed(_done=None) -> None:  # one batch in flight per worker, the next when it is done
            if _done is not None:
                bar.update()
            with lock:
                if not queue:
                    return
                batch = queue.popleft()
                future = pool.submit(run, batch)
                submitted.append((batch, future))
            future.add_done_callback(feed)

        for _ in range(workers):
            feed()
        while True:
            with lock:
                batch = queue.popleft() if queue else None
            if batch is None:
                break
            collect(batch, run(batch))
            bar.update()
        for batch, future in submitted:  # every batch is taken: the list is complete
            collect(batch, future.result())
    bar.close()


def _run_batch(cfg: EvalConfig, batch: Batch) -> tuple[dict[tuple, dict[str, np.ndarray]], float]:
    """``run_trials`` of one batch: per (method, N, M, P, training seed), each trial's outcome;
    and the batch's wall time (s), policies built and checkpoints read included."""
    start = time.perf_counter()
    methods = {name: cfg.method_defs[name] for name in batch.names}
    base = dataclasses.replace(cfg.env, n_robots=batch.n, n_objects=batch.m)
    cells = {p: dataclasses.replace(base, heavy_prob=p) for p in batch.probs}
    policies, streams, reusable = [], [], {}
    for name, seed, p in batch.blocks:
        method = methods[name]
        if (name, seed) in reusable:  # a policy that draws nothing serves every P of its seed
            policy = reusable[(name, seed)]
        else:  # as a cell of its own would build it: One's draws from a generator of cfg.seed
            policy = make_policy(
                name,
                method,
                method.env_config(cells[p]),
                generator=torch.Generator(device=cfg.device).manual_seed(cfg.seed),
                checkpoint_dir=cfg.checkpoint_dir,
                train_seed=seed,
                device=cfg.device,
                allow_method_mismatch=cfg.allow_method_mismatch,
                concentration_scale=cfg.concentration_scale,
                run_checkpoint=cfg.run_checkpoint,
            )
            if getattr(policy, "generator", None) is None:
                reusable[(name, seed)] = policy
        policies.append(policy)
        sampled = cfg.action == "sample" and method.policy == "learned"
        key = stream_seed(cfg.seed, batch.n, batch.m, p, seed)
        streams.append(RNGStream(key, cfg.device) if sampled else None)
    if cfg.action == "mean":  # each learned method's seeds as one vmap-ed call
        for name, seeds in zip(batch.names, batch.seeds, strict=True):
            actors = [reusable.get((name, seed)) for seed in seeds]
            if methods[name].policy == "learned" and None not in actors and Population.fits(actors):
                population = Population.of_actors(
                    actors, [len(batch.probs) * cfg.trials] * len(seeds)
                )
                policies = [population if p in actors else p for p in policies]
    policy = BlockPolicy(policies, cfg.trials, streams)

    variant = methods[batch.names[0]].env_config  # the same for every method of the batch
    initial = {}  # the initial states of each P's cell, drawn exactly as an env of its own does
    for p, cell in cells.items():
        drawn = TransportEnv(variant(cell), num_envs=cfg.trials, device=cfg.device, seed=cfg.seed)
        drawn.reset()
        initial[p] = drawn.snapshot()["state"]
    num_envs = len(batch.blocks) * cfg.trials
    env = TransportEnv(variant(base), num_envs=num_envs, device=cfg.device, seed=cfg.seed)
    state = torch.cat([initial[p] for _, _, p in batch.blocks])
    env.restore({"state": state, "rng": env.rng.get_state()})
    with set_exploration_type(EXPLORATION[cfg.action]), torch.inference_mode():
        result = run_trials(env, policy, shrink=True, stop_fixed=True)
    out = {}
    for b, (name, seed, p) in enumerate(batch.blocks):
        index = slice(b * cfg.trials, (b + 1) * cfg.trials)
        out[(name, batch.n, batch.m, p, seed)] = {
            k: v[index].cpu().numpy() for k, v in result.items()
        }
    return out, time.perf_counter() - start
