"""MADDPG training of the structured policy and its ablations (SPEC §2), from torchrl parts,
optionally after a behaviour-cloning warm start (mtorch/warm_start.py) and before an
evolution-strategies fine-tuning phase (mtorch/es.py).

``mtorch-train method=local seed=2`` (or ``python -m mtorch.train ...``) trains one method with
one seed into its run dir: ``train/*.csv`` metrics (torchrl logger), ``checkpoints/last.pt``
(everything, for ``resume=true``; ``es.pt`` beside it in the ES phase), ``checkpoints/actor.pt``
(the final actor, small) and ``checkpoints/best.pt`` (the actor with the best held-out
evaluation: highest SR, then lowest TT).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs.transforms import MultiStepTransform
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators
from torchrl.record.loggers import get_logger
from tqdm import tqdm

from mtorch.algos import ppo
from mtorch.config import CONF_DIR, PPOConfig, TrainConfig, register_configs, to_typed
from mtorch.envs import TransportEnv
from mtorch.es import EvolutionStrategies
from mtorch.eval.evaluate import evaluate_cell
from mtorch.io import atomic_write
from mtorch.modules.actor import GLOBAL_STATE, make_actor, make_critic, observation_signature
from mtorch.modules.scripted import SCRIPTED
from mtorch.warm_start import clamp_target, clone_expert

register_configs()

EXPERT = ("agents", "expert_action")  # the hand-set action, target of the cloning term
STEPS = ("agents", "steps_to_next_obs")  # steps behind an n-step target (read by the TD0 estimator)
ES_STATE = "es.pt"  # the ES phase's state, next to last.pt
STORED_KEYS = [  # what a transition keeps in the replay buffer
    ("agents", "observation"),
    ("agents", "action"),
    ("next", "agents", "observation"),
    ("next", "agents", "reward"),
    ("next", "agents", "done"),
    ("next", "agents", "terminated"),
]


def train(cfg: TrainConfig, output_dir: str | Path) -> dict[str, float]:
    """Train ``cfg.method`` with ``cfg.algo``; returns the final metrics (``train/…``,
    ``eval/…``)."""
    if isinstance(cfg.algo, PPOConfig):
        return _train_iterations(cfg, Path(output_dir))
    return _train_maddpg(cfg, output_dir)


def _train_iterations(cfg: TrainConfig, output_dir: Path) -> dict[str, float]:
    """The driver of an algorithm behind mtorch/algos' interface: iterate, log, evaluate on
    held-out trials (``best.pt``), checkpoint (``last.pt``) and resume exactly."""
    algo = cfg.algo
    ckpt_dir = output_dir / "checkpoints"

    # -- seeding ---------------------------------------------------------------------------
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    env_cfg = cfg.method.env_config(cfg.env)

    # -- environments and modules ------------------------------------------------------------
    env = TransportEnv(env_cfg, num_envs=algo.num_envs, device=cfg.device, seed=cfg.seed)
    actor, architecture = ppo.make_actor(env, algo)
    actor = actor.to(cfg.device)
    learner = ppo.PPO(algo, env, actor, cfg.device)

    # -- resume ------------------------------------------------------------------------------
    counters = {"iterations": 0, "last_eval": 0, "last_checkpoint": 0, "wall_time": 0.0}
    if cfg.resume and (ckpt_dir / "last.pt").is_file():
        saved = _load(ckpt_dir / "last.pt", cfg.device)
        actor.load_state_dict(saved["actor"])
        learner.load_state_dict(saved["algorithm"])
        env.restore(_snapshot_from_plain(saved["env"], env))
        counters = saved["counters"]
        learner.start()
        torch.set_rng_state(saved["rng"])
    else:
        learner.start()

    # -- logging ---------------------------------------------------------------------------
    logger = _make_logger(cfg, output_dir)
    bar = tqdm(
        total=algo.total_frames,
        initial=learner.frames,
        unit="frame",
        disable=not cfg.progress,
        dynamic_ncols=True,
        mininterval=10.0,
    )
    metrics: dict[str, float] = {}
    clock = time.perf_counter()

    def save() -> None:
        payload = {
            **_actor_payload(actor, cfg, env_cfg, architecture),
            "algorithm": learner.state_dict(),
            "env": _snapshot_to_plain(env.snapshot()),
            "counters": dict(counters),
            "rng": torch.get_rng_state(),
        }
        atomic_write(ckpt_dir / "last.pt", lambda tmp: torch.save(payload, tmp))

    # -- loop ------------------------------------------------------------------------------
    while not learner.done():
        frames_before = learner.frames
        metrics.update(learner.step())
        counters["iterations"] += 1
        frames = learner.frames
        elapsed = counters["wall_time"] + time.perf_counter() - clock
        metrics["train/frames_per_s"] = frames / max(elapsed, 1e-9)
        for name, value in metrics.items():
            logger.log_scalar(name, value, step=frames)
        if frames - counters["last_eval"] >= cfg.eval_every:
            counters["last_eval"] = frames
            evaluation = _evaluate(actor, cfg, env_cfg)
            for name, value in evaluation.items():
                logger.log_scalar(name, value, step=frames)
            bar.set_postfix(SR=evaluation["eval/SR"], TT=evaluation["eval/TT"], refresh=False)
            _keep_best(
                evaluation,
                counters,
                frames,
                ckpt_dir / "best.pt",
                actor,
                cfg,
                env_cfg,
                architecture,
            )
        bar.update(frames - frames_before)
        bar.set_description(
            f"R1={metrics.get('train/R1', math.nan):.2f} "
            f"R2={metrics.get('train/R2', math.nan):.1f}",
            refresh=False,
        )
        if learner.done() or frames - counters["last_checkpoint"] >= cfg.checkpoint_every:
            counters["last_checkpoint"] = frames
            clock, counters["wall_time"] = time.perf_counter(), elapsed
            save()
    learner.close()
    bar.close()
    if not (ckpt_dir / "last.pt").is_file():
        save()

    # -- final evaluation ----------------------------------------------------------------------
    evaluation = _evaluate(actor, cfg, env_cfg)
    for name, value in evaluation.items():
        logger.log_scalar(name, value, step=learner.frames)
    metrics.update(evaluation)
    _keep_best(
        evaluation,
        counters,
        learner.frames,
        ckpt_dir / "best.pt",
        actor,
        cfg,
        env_cfg,
        architecture,
    )
    _save_actor(ckpt_dir / "actor.pt", actor, cfg, env_cfg, architecture)
    metrics.update({f"best/{k.split('/')[-1]}": v for k, v in counters["best"].items()})
    metrics["train/frames"] = learner.frames
    return metrics


def _train_maddpg(cfg: TrainConfig, output_dir: str | Path) -> dict[str, float]:
    """Train ``cfg.method`` with MADDPG; returns the final metrics (``train/…``, ``eval/…``)."""
    output_dir = Path(output_dir)
    algo = cfg.algo
    ckpt_dir = output_dir / "checkpoints"

    # -- seeding ---------------------------------------------------------------------------
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    env_cfg = cfg.method.env_config(cfg.env)

    # -- environments ------------------------------------------------------------------------
    env = TransportEnv(env_cfg, num_envs=algo.num_envs, device=cfg.device, seed=cfg.seed)

    # -- modules ---------------------------------------------------------------------------
    actor = make_actor(env, algo.depth, algo.num_cells, algo.action_margin).to(cfg.device)
    critic = make_critic(env, algo.depth, algo.num_cells, algo.critic_state).to(cfg.device)
    cloning = algo.bc_weight > 0  # the replayed hand-set action is needed only then
    stored = STORED_KEYS + ([EXPERT] if cloning else [])
    if algo.critic_state:
        stored += GLOBAL_STATE + [("next", *k) for k in GLOBAL_STATE]
    if algo.n_steps > 1:
        stored += [STEPS]
    noise = AdditiveGaussianModule(
        spec=env.full_action_spec_unbatched[env.action_key].to(cfg.device),
        sigma_init=float(algo.sigma_init),
        sigma_end=float(algo.sigma_end),
        annealing_num_steps=algo.anneal_frames,
        action_key=env.action_key,
        device=cfg.device,
    )
    explore = TensorDictSequential(actor, noise)
    expert = SCRIPTED[algo.expert](env_cfg.n_neighbours, action_key=EXPERT)  # the cloning target

    # -- loss and target updates -------------------------------------------------------------
    loss = DDPGLoss(
        actor_network=actor,
        value_network=critic,
        delay_actor=True,
        delay_value=True,
        loss_function="l2",
    )
    loss.set_keys(
        state_action_value=("agents", "state_action_value"),
        reward=env.reward_key,
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=algo.gamma)
    loss.value_estimator.set_keys(steps_to_next_obs=STEPS)
    target_update = SoftUpdate(loss, tau=algo.tau)
    optimisers = {
        "actor": torch.optim.Adam(
            loss.actor_network_params.flatten_keys().values(), lr=algo.actor_lr
        ),
        "critic": torch.optim.Adam(
            loss.value_network_params.flatten_keys().values(), lr=algo.critic_lr
        ),
    }

    # -- buffer ----------------------------------------------------------------------------
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(algo.buffer_size, device=cfg.device),
        sampler=RandomSampler(),
        batch_size=algo.batch_size,
    )
    to_buffer = _Transitions(buffer, stored, algo, env.reward_key)

    # -- resume, or warm start ---------------------------------------------------------------
    counters = {
        "frames": 0,
        "iterations": 0,
        "episodes": 0,
        "updates": 0,
        "last_eval": 0,
        "last_checkpoint": 0,
        "wall_time": 0.0,
    }
    episode_sums = torch.zeros(algo.num_envs, 2, device=cfg.device)  # running R1, R2
    rng_state = None
    warm: dict[str, float] = {}
    if cfg.resume and (ckpt_dir / "last.pt").is_file():
        saved = torch.load(ckpt_dir / "last.pt", map_location=cfg.device, weights_only=False)
        loss.load_state_dict(saved["loss"])
        noise.load_state_dict(saved["noise"])
        for name, opt in optimisers.items():
            opt.load_state_dict(saved["optimisers"][name])
        env.restore(saved["env"])
        buffer.loads(ckpt_dir / "buffer")
        to_buffer.load_state_dict(saved["n_step_tail"])
        counters, episode_sums, rng_state = saved["counters"], saved["episode_sums"], saved["rng"]
    elif algo.warm_start != "none":
        warm = clone_expert(
            actor,
            env_cfg,
            algo,
            cfg.device,
            seed=cfg.seed + 7919,
            prepare=_with_agent_done,
            # its own n-step tail: the clone's rollouts are another stream than the collector's
            to_buffer=_Transitions(buffer, stored, algo, env.reward_key),
        )

    # -- collector -------------------------------------------------------------------------
    remaining = algo.total_frames - counters["frames"]
    collector = Collector(
        env,
        explore,
        frames_per_batch=algo.frames_per_batch,
        total_frames=max(remaining, algo.frames_per_batch),
        init_random_frames=max(algo.init_random_frames - counters["frames"], 0),
        device=cfg.device,
        auto_register_policy_transforms=False,
    )
    if rng_state is not None:
        torch.set_rng_state(rng_state)

    # -- logging ---------------------------------------------------------------------------
    logger = _make_logger(cfg, output_dir)
    bar = tqdm(
        total=algo.total_frames,
        initial=counters["frames"],
        unit="frame",
        disable=not cfg.progress,
        dynamic_ncols=True,
        mininterval=10.0,
    )
    for name, value in warm.items():
        logger.log_scalar(name, value, step=counters["frames"])
    metrics: dict[str, float] = dict(warm)
    clock = time.perf_counter()

    # -- loop ------------------------------------------------------------------------------
    timers = {"collect": 0.0, "update": 0.0}
    tick = time.perf_counter()
    for data in collector if remaining > 0 else []:
        timers["collect"] += time.perf_counter() - tick
        data = _with_agent_done(data, env)
        if cloning:
            expert_action = expert(data.reshape(-1)).get(EXPERT)
            data.set(EXPERT, expert_action.reshape(data.get(env.action_key).shape))
        stats = _episode_stats(data, episode_sums)
        to_buffer(data)
        counters["frames"] += data.numel()
        counters["iterations"] += 1
        noise.step(data.numel())

        tick = time.perf_counter()
        if counters["frames"] >= algo.init_random_frames and len(buffer) >= algo.batch_size:
            for _ in range(algo.updates_per_batch):
                batch = buffer.sample()
                losses = loss(batch)
                actor_loss = losses["loss_actor"]
                bc_weight = algo.bc_weight_at(counters["frames"])
                if bc_weight > 0:
                    imitation = _imitation_loss(actor, batch, env.action_key, algo.action_margin)
                    actor_loss = actor_loss + bc_weight * imitation
                    metrics["train/loss_bc"] = imitation.item()
                # while the critic warms up (after a warm start) only the critic learns
                critic_only = counters["frames"] < algo.critic_warmup_frames
                total = losses["loss_value"] + (0.0 if critic_only else actor_loss)
                for opt in optimisers.values():
                    opt.zero_grad(set_to_none=True)
                total.backward()
                for group in optimisers.values():
                    torch.nn.utils.clip_grad_norm_(
                        group.param_groups[0]["params"], algo.max_grad_norm
                    )
                    group.step()
                target_update.step()
                counters["updates"] += 1
            metrics["train/loss_actor"] = losses["loss_actor"].item()
            metrics["train/loss_value"] = losses["loss_value"].item()
        timers["update"] += time.perf_counter() - tick

        if stats["episodes"]:
            counters["episodes"] += stats.pop("episodes")
            metrics.update({f"train/{k}": v for k, v in stats.items()})
        metrics["train/sigma"] = noise.sigma.item()
        metrics["train/episodes"] = counters["episodes"]
        elapsed = counters["wall_time"] + time.perf_counter() - clock
        metrics["train/frames_per_s"] = counters["frames"] / max(elapsed, 1e-9)

        for name, value in metrics.items():
            if name not in warm:
                logger.log_scalar(name, value, step=counters["frames"])
        if counters["frames"] - counters["last_eval"] >= cfg.eval_every:
            counters["last_eval"] = counters["frames"]
            evaluation = _evaluate(actor, cfg, env_cfg)
            for name, value in evaluation.items():
                logger.log_scalar(name, value, step=counters["frames"])
            bar.set_postfix(SR=evaluation["eval/SR"], TT=evaluation["eval/TT"], refresh=False)
            _keep_best(
                evaluation, counters, counters["frames"], ckpt_dir / "best.pt", actor, cfg, env_cfg
            )
        bar.update(data.numel())
        bar.set_description(
            f"R1={metrics.get('train/R1', math.nan):.2f} "
            f"R2={metrics.get('train/R2', math.nan):.1f}",
            refresh=False,
        )

        done = counters["frames"] >= algo.total_frames
        if done or counters["frames"] - counters["last_checkpoint"] >= cfg.checkpoint_every:
            counters["last_checkpoint"] = counters["frames"]
            clock, counters["wall_time"] = time.perf_counter(), elapsed
            _save_checkpoint(
                ckpt_dir,
                cfg,
                env,
                actor,
                loss,
                noise,
                optimisers,
                to_buffer,
                counters,
                episode_sums,
            )
        if done:
            break
        tick = time.perf_counter()
    collector.shutdown()
    bar.close()
    if remaining <= 0 and not (ckpt_dir / "last.pt").is_file():  # a warm start and no MADDPG
        _save_checkpoint(
            ckpt_dir, cfg, env, actor, loss, noise, optimisers, to_buffer, counters, episode_sums
        )

    # -- final evaluation (done already if a resumed run had reached the ES phase) -------------
    if not (cfg.resume and (ckpt_dir / ES_STATE).is_file()):
        evaluation = _evaluate(actor, cfg, env_cfg)
        for name, value in evaluation.items():
            logger.log_scalar(name, value, step=counters["frames"])
        metrics.update(evaluation)
        _keep_best(
            evaluation, counters, counters["frames"], ckpt_dir / "best.pt", actor, cfg, env_cfg
        )
    if algo.es_iterations:
        metrics.update(_evolve(actor, cfg, env_cfg, ckpt_dir, logger, counters))
    _save_actor(ckpt_dir / "actor.pt", actor, cfg, env_cfg)
    metrics.update({f"best/{k.split('/')[-1]}": v for k, v in counters["best"].items()})
    metrics["train/frames"] = counters["frames"]
    metrics["train/updates"] = counters["updates"]
    metrics["time/collect_s"], metrics["time/update_s"] = timers["collect"], timers["update"]
    return metrics


def _evolve(actor, cfg: TrainConfig, env_cfg, ckpt_dir: Path, logger, counters: dict) -> dict:
    """The ES phase (mtorch/es.py) on trials of the held-out evaluation's cell and horizon, for
    ``algo.es_iterations`` iterations or until it has rolled ``algo.es_frames``, evaluated every
    ``algo.es_eval_every`` iterations (and at its end) to choose ``best.pt``.
    Its state goes to ``checkpoints/es.pt`` after every iteration, for ``resume=true``.

    The population's mean R1 and R2 (``train/R1``, ``train/R2``) and the evaluations
    (``eval/…``) continue MADDPG's curves, at the frames rolled so far. The population's trials
    run to completion (up to the evaluation horizon), so their returns compare across methods
    of this phase, not with MADDPG's 150-step episodes."""
    algo, path = cfg.algo, ckpt_dir / ES_STATE
    es = EvolutionStrategies(
        actor, algo, dataclasses.replace(env_cfg, horizon=cfg.eval_horizon), cfg.seed, cfg.device
    )
    if cfg.resume and path.is_file():
        saved = torch.load(path, map_location=cfg.device, weights_only=False)
        es.load_state_dict(saved["es"])
        counters.update(saved["counters"])
    evaluation: dict[str, float] = {}
    bar = tqdm(
        range(es.iteration, algo.es_iterations),
        initial=es.iteration,
        total=algo.es_iterations,
        unit="it",
        desc="ES",
        disable=not cfg.progress,
        dynamic_ncols=True,
    )

    def spent() -> bool:
        return 0 < algo.es_frames <= counters.get("es_frames", 0)

    for _ in bar:
        if spent():
            break
        rolled = es.step()
        counters["es_iterations"] = es.iteration
        counters["es_frames"] = counters.get("es_frames", 0) + int(rolled.pop("es/frames"))
        for name, value in rolled.items():  # the returns continue MADDPG's curves (by frames)
            step = (
                counters["frames"] + counters["es_frames"]
                if name.startswith("train/")
                else es.iteration
            )
            logger.log_scalar(name, value, step=step)
        bar.set_postfix(cost=rolled["es/cost_mean"], refresh=False)
        last = es.iteration == algo.es_iterations or spent()
        if es.iteration % algo.es_eval_every == 0 or last:
            evaluation = _evaluate(actor, cfg, env_cfg)
            for name, value in evaluation.items():
                logger.log_scalar(name, value, step=counters["frames"] + counters["es_frames"])
            _keep_best(
                evaluation, counters, counters["frames"], ckpt_dir / "best.pt", actor, cfg, env_cfg
            )
        atomic_write(
            path, lambda tmp: torch.save({"es": es.state_dict(), "counters": counters}, tmp)
        )
    bar.close()
    if not evaluation:  # resumed after the last iteration
        evaluation = _evaluate(actor, cfg, env_cfg)
    return {**evaluation, "es/iterations": es.iteration, "es/frames": counters.get("es_frames", 0)}


class _Transitions:
    """Adds collected ``[num_envs, T]`` batches to the replay buffer as single transitions, each
    turned into an n-step one by torchrl's ``MultiStepTransform`` when ``algo.n_steps > 1``.

    The transform keeps the last ``n_steps`` frames of each batch to complete them with the next,
    so a transition enters the buffer ``n_steps`` frames late. Its done flags are gathered with
    the n-th next observation (``done_keys=[]``), so a transition whose episode ends inside its
    window does not bootstrap from the terminal observation.
    """

    def __init__(self, buffer: ReplayBuffer, stored: list, algo, reward_key) -> None:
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
        tail = None if self.multi_step is None else self.multi_step._buffer
        return {"tail": tail}

    def load_state_dict(self, state: dict) -> None:
        if self.multi_step is not None:
            self.multi_step._buffer = state["tail"]


def _imitation_loss(actor, batch: TensorDictBase, action_key, action_margin) -> torch.Tensor:
    """Mean squared distance of the actor's action to the hand-set action (inside the range that
    tanh can reach)."""
    predicted = actor(batch.select(("agents", "observation"))).get(action_key)
    target = clamp_target(batch.get(EXPERT), action_margin)
    return torch.nn.functional.mse_loss(predicted, target)


def _keep_best(
    evaluation: dict,
    counters: dict,
    frames: int,
    path: Path,
    actor,
    cfg,
    env_cfg,
    architecture=None,
) -> None:
    """Save the actor to ``path`` when ``evaluation`` beats the best so far (``_better``)."""
    if _better(evaluation, counters.get("best")):
        counters["best"] = {
            "eval/SR": evaluation["eval/SR"],
            "eval/TT": evaluation["eval/TT"],
            "frames": frames,
            "es_iterations": counters.get("es_iterations", 0),
        }
        _save_actor(path, actor, cfg, env_cfg, architecture)


def _better(evaluation: dict, best: dict | None) -> bool:
    """Model selection on the held-out evaluation trials: higher SR, then lower TT."""
    if best is None:
        return True
    tt, best_tt = evaluation["eval/TT"], best["eval/TT"]
    tt = math.inf if math.isnan(tt) else tt
    best_tt = math.inf if math.isnan(best_tt) else best_tt
    return (evaluation["eval/SR"], -tt) > (best["eval/SR"], -best_tt)


def _with_agent_done(data: TensorDictBase, env: TransportEnv) -> TensorDictBase:
    """Copy the root done flags into the agents group, shaped like the per-robot reward, as
    DDPGLoss reads reward and done from the same group."""
    shape = data.get(("next", *env.reward_key)).shape
    for key in ("done", "terminated"):
        data.set(("next", "agents", key), data.get(("next", key)).unsqueeze(-1).expand(shape))
    return data


def _episode_stats(data: TensorDictBase, sums: torch.Tensor) -> dict:
    """Mean R1, R2, delivered fraction and success of the episodes that ended in ``data``
    ([num_envs, T]); ``sums`` carries the running returns across batches (updated in place)."""
    r1 = data.get(("next", "info", "r1")).squeeze(-1)  # [B, T]
    r2 = data.get(("next", "info", "r2")).squeeze(-1)
    done = data.get(("next", "done")).squeeze(-1)
    terminated = data.get(("next", "terminated")).squeeze(-1)
    delivered = data.get(("next", "objects", "delivered")).squeeze(-1).float().mean(-1)  # [B, T]
    ended = {"R1": [], "R2": [], "delivered": [], "success": []}
    for t in range(done.shape[1]):  # over the few steps of the batch, vectorised over scenarios
        sums += torch.stack([r1[:, t], r2[:, t]], -1)
        finished = done[:, t]
        if finished.any():
            ended["R1"].append(sums[finished, 0])
            ended["R2"].append(sums[finished, 1])
            ended["delivered"].append(delivered[finished, t])
            ended["success"].append(terminated[finished, t].float())
            sums[finished] = 0.0
    if not ended["R1"]:
        return {"episodes": 0}
    stats = {k: torch.cat(v).mean().item() for k, v in ended.items()}
    stats["episodes"] = int(sum(len(v) for v in ended["R1"]))
    return stats


@torch.no_grad()
def _evaluate(actor, cfg: TrainConfig, env_cfg) -> dict[str, float]:
    """SR and TT at the training cell over held-out trials (SPEC §4)."""
    eval_cfg = dataclasses.replace(env_cfg, horizon=cfg.eval_horizon)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        result = evaluate_cell(
            eval_cfg, cfg.method, cfg.eval_trials, cfg.eval_seed, actor, cfg.device
        )
    return {f"eval/{k}": v for k, v in result.items()}


def _actor_payload(actor, cfg: TrainConfig, env_cfg, architecture: dict | None = None) -> dict:
    """What rebuilds the actor anywhere (mtorch.modules.actor.load_actor): its weights, the
    observation layout it reads, its architecture, and the run's resolved config."""
    if architecture is None:  # MADDPG's deterministic actor
        architecture = {
            "depth": cfg.algo.depth,
            "num_cells": cfg.algo.num_cells,
            "action_margin": cfg.algo.action_margin,
        }
    return {
        "actor": actor.state_dict(),
        "signature": observation_signature(env_cfg),
        "architecture": architecture,
        "config": OmegaConf.to_container(OmegaConf.structured(cfg)),
    }


def _save_actor(path: Path, actor, cfg: TrainConfig, env_cfg, architecture=None) -> None:
    payload = _actor_payload(actor, cfg, env_cfg, architecture)
    atomic_write(path, lambda tmp: torch.save(payload, tmp))


def _save_checkpoint(ckpt_dir, cfg, env, actor, loss, noise, optimisers, to_buffer, counters, sums):
    """Everything a resumed run needs to continue exactly, written atomically: the buffer goes to
    a fresh folder that replaces the old one, then ``last.pt`` that refers to it."""
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    fresh = ckpt_dir / "buffer.tmp"
    shutil.rmtree(fresh, ignore_errors=True)
    to_buffer.buffer.dumps(fresh)
    old = ckpt_dir / "buffer.old"
    shutil.rmtree(old, ignore_errors=True)
    if (ckpt_dir / "buffer").exists():
        (ckpt_dir / "buffer").rename(old)
    fresh.rename(ckpt_dir / "buffer")
    shutil.rmtree(old, ignore_errors=True)
    payload = {
        **_actor_payload(actor, cfg, env.cfg),
        "loss": loss.state_dict(),
        "noise": noise.state_dict(),
        "optimisers": {name: opt.state_dict() for name, opt in optimisers.items()},
        "env": env.snapshot(),
        "n_step_tail": to_buffer.state_dict(),
        "counters": dict(counters),
        "episode_sums": sums.clone(),
        "rng": torch.get_rng_state(),
    }
    atomic_write(ckpt_dir / "last.pt", lambda tmp: torch.save(payload, tmp))


def _make_logger(cfg: TrainConfig, output_dir: Path):
    return get_logger(
        cfg.logger,
        logger_name=str(output_dir),
        experiment_name="train",
        wandb_kwargs={"config": OmegaConf.to_container(OmegaConf.structured(cfg))},
    )


def _load(path: Path, device: str) -> dict:
    """A checkpoint of tensors and plain data, refusing anything that would run code."""
    return torch.load(path, map_location=device, weights_only=True)


def _snapshot_to_plain(snapshot: dict) -> dict:
    """The env's snapshot as tensors and dicts only (loadable with ``weights_only=True``)."""
    return {"state": snapshot["state"].to_dict(), "rng": snapshot["rng"]}


def _snapshot_from_plain(plain: dict, env: TransportEnv) -> dict:
    state = TensorDict(plain["state"], batch_size=[env.num_envs], device=env.device)
    return {"state": state, "rng": plain["rng"]}


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="train")
def main(cfg: DictConfig) -> float:
    """Train; return the held-out cost with failures counted, which a sweeper minimises."""
    from mtorch.search import objective  # the cost's formula: mtorch/search.py

    metrics = train(to_typed(cfg, TrainConfig), Path(HydraConfig.get().runtime.output_dir))
    cost = objective(metrics)
    print(" ".join(f"{k}={v:.4g}" for k, v in {**metrics, "eval/cost": cost}.items()))
    return cost


if __name__ == "__main__":
    main()
