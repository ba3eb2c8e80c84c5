"""The study's figures (docs/method.md): training curves with their phases, SR/TT over the
grids, and one episode's robot trajectories (with the moments of priority communication) and
priorities.

Figures are drawn on :class:`matplotlib.figure.Figure` objects, which render with Agg and touch
no global pyplot state, and each is saved as PNG and PDF atomically. Every drawing function returns
the paths it wrote.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import torch
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from tensordict.nn import TensorDictModuleBase

from mtorch.envs.transport import TransportConfig, TransportEnv, advance
from mtorch.eval.stats import REFERENCES
from mtorch.io import atomic_write

FORMATS = ("png", "pdf")
DPI = 150


def save(fig: Figure, out_dir: Path, name: str) -> list[Path]:
    """Write ``fig`` as ``<out_dir>/<name>.png`` and ``.pdf``, each atomically. The PDF carries
    no creation date, so that the same figure gives the same bytes."""
    metadata = {"pdf": {"CreationDate": None}}
    return [
        atomic_write(
            Path(out_dir) / f"{name}.{ext}",
            lambda tmp, ext=ext: fig.savefig(tmp, format=ext, dpi=DPI, metadata=metadata.get(ext)),
        )
        for ext in FORMATS
    ]


def _colours(n: int) -> list:
    return [f"C{i % 10}" for i in range(n)]


# --------------------------------------------------------------------------------------------
# Training curves
# --------------------------------------------------------------------------------------------

TRAIN_PANELS = {
    "train/R1": "R1 per episode (objects delivered)",
    "train/R2": "R2 per episode (distance objects moved, m)",
    "eval/SR": "held-out SR (fraction of trials)",
    "eval/TT": "held-out TT (s, successful trials)",
}
PHASE_SHADES = {"warm start": "0.75", "ES": "0.93"}
"""Grey of each training phase's shading (the methods have the colours); an RL phase (MADDPG,
MAPPO, ...) is 0.85."""


def training_curves(
    curves: pd.DataFrame,
    out_dir: Path,
    phases: pd.DataFrame | None = None,
    points: int = 200,
    smooth: int = 5,
) -> list[Path]:
    """R1, R2 and the held-out SR and TT against frames, one line per method: the mean over
    seeds where every seed has logged, a band from the lowest to the highest seed there, and
    each seed's own curve as a thin line over its whole range.

    ``curves`` is tidy (method, seed, metric, frames, value; see
    :func:`~mtorch.eval.training.read_curves`), its frames as the runs logged them. ``phases``
    (method, seed, phase, start, end; :func:`~mtorch.eval.training.read_phases`) puts the curves
    on the axis of all environment frames, from 0 with the warm start (each run is shifted by
    its warm start's length), and shades and labels each phase. Each seed's training curve is
    smoothed with a rolling mean over ``smooth`` logged points (the evaluations are not). Writes ``training_curves.png|pdf``."""
    shift = _warm_start_frames(phases)
    curves = curves.assign(
        frames=curves["frames"]
        + [shift.get((m, s), 0.0) for m, s in zip(curves["method"], curves["seed"], strict=True)]
    )
    panels = {k: v for k, v in TRAIN_PANELS.items() if k in set(curves["metric"])}
    cols = min(len(panels), 2)
    rows = -(-len(panels) // cols)
    fig = Figure(figsize=(5.2 * cols, 3.6 * rows + 1.0), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False, sharex=True)).ravel()
    methods = list(dict.fromkeys(curves["method"]))
    for ax, (metric, label) in zip(axes, panels.items(), strict=False):
        _shade_phases(ax, phases)
        for method, colour in zip(methods, _colours(len(methods)), strict=True):
            runs = curves[(curves["method"] == method) & (curves["metric"] == metric)]
            if runs.empty:
                continue
            for _, run in runs.groupby("seed"):
                run = run.sort_values("frames")
                ax.plot(run["frames"], run["value"], color=colour, linewidth=0.5, alpha=0.35)
            # the held-out evaluations are few and already means over many trials: unsmoothed
            window = 1 if metric.startswith("eval/") else smooth
            frames, per_seed = aligned_seeds(runs, points, window, common=True)  # [F], [S, F]
            with warnings.catch_warnings():  # a TT no seed has (no trial solved) stays a gap
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, low, high = (f(per_seed, 0) for f in (np.nanmean, np.nanmin, np.nanmax))
            ax.plot(
                frames,
                mean,
                color=colour,
                linewidth=1.8,
                label=f"{method} ({len(per_seed)} seed{'s' if len(per_seed) > 1 else ''})",
            )
            ax.fill_between(frames, low, high, color=colour, alpha=0.2, linewidth=0)
        ax.set(ylabel=label, title=metric)
        ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
    for ax in axes[len(panels) :]:
        ax.set_visible(False)
    xlabel = "frames (environment steps" + (
        ", warm start included)" if any(shift.values()) else ")"
    )
    for ax in axes[max(0, len(panels) - cols) : len(panels)]:
        ax.set_xlabel(xlabel)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="outside lower center",
        ncols=min(len(labels), 4),
        title="bold: mean over seeds (band: min-max) where all seeds logged; thin: each seed",
    )
    return save(fig, out_dir, "training_curves")


def _warm_start_frames(phases: pd.DataFrame | None) -> dict[tuple[str, int], float]:
    """(method, seed) -> the end of that run's warm start (0 without one)."""
    if phases is None or phases.empty:
        return {}
    warm = phases[phases["phase"].str.startswith("warm start")]
    return {(m, int(s)): float(e) for m, s, e in zip(warm.method, warm.seed, warm.end, strict=True)}


def _shade_phases(ax, phases: pd.DataFrame | None) -> None:
    """Shade each phase (in greys, apart from the methods' colours) over the span of all runs,
    from the earliest start to the latest end, with its name at the top of the panel: across a
    wide phase, or upright beside a narrow one."""
    if phases is None or phases.empty:
        return
    span = _span(phases)
    for phase, rows in phases.groupby("phase", sort=False):
        start, end = rows["start"].min(), rows["end"].max()
        shade = next((s for k, s in PHASE_SHADES.items() if phase.startswith(k)), "0.85")
        ax.axvspan(start, end, color=shade, alpha=0.5, linewidth=0, zorder=0)
        ax.axvline(end, color="0.5", linewidth=0.8, linestyle="--", zorder=0)
        wide = end - start > 0.15 * span
        ax.annotate(
            phase,
            ((start + end) / 2 if wide else end, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(0, -4) if wide else (3, -4),
            textcoords="offset points",
            ha="center" if wide else "left",
            va="top",
            rotation=0 if wide else 90,
            fontsize=7,
            color="0.25",
        )


def _span(phases: pd.DataFrame) -> float:
    return float(phases["end"].max() - phases["start"].min()) or 1.0


def aligned_seeds(
    runs: pd.DataFrame, points: int, smooth: int, common: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Each seed's (frames, value) curve, rolling-mean smoothed over ``smooth`` points, on one
    grid of ``points`` frames. The grid runs from the first to the last frame logged by any seed
    (NaN outside a seed's own range), or with ``common`` over the range every seed logged, so
    that a mean over seeds does not jump where a seed starts or stops. Returns the grid [F] and
    the values [S, F]."""
    ranges = runs.groupby("seed")["frames"].agg(["min", "max"])
    low, high = (
        (ranges["min"].max(), ranges["max"].min())
        if common
        else (
            ranges["min"].min(),
            ranges["max"].max(),
        )
    )
    if high < low:  # the seeds' ranges do not overlap: fall back to the union
        low, high = ranges["min"].min(), ranges["max"].max()
    grid = np.linspace(low, high, points)
    rows = []
    for _, run in runs.groupby("seed"):
        run = run.sort_values("frames").drop_duplicates("frames", keep="last")
        value = run["value"].rolling(smooth, min_periods=1).mean().to_numpy(dtype=float)
        rows.append(
            np.interp(grid, run["frames"].to_numpy(dtype=float), value, left=np.nan, right=np.nan)
        )
    return grid, np.stack(rows)


# --------------------------------------------------------------------------------------------
# SR and TT over the grids
# --------------------------------------------------------------------------------------------


def sr_tt_vs_m(results_or_agg: pd.DataFrame, out_dir: Path, grid: str = "A") -> list[Path]:
    """SR and TT (s) against M for each N of ``grid`` (A: scalability), one line per method,
    error bars the 95% CI over training seeds where there is one. Accepts the tidy results or
    :func:`~mtorch.eval.report.aggregate`'s output. Writes ``sr_tt_vs_m.png|pdf``."""
    return _sr_tt_vs(_aggregated(results_or_agg), grid, "M", "N", out_dir, "sr_tt_vs_m")


def sr_tt_vs_p(results_or_agg: pd.DataFrame, out_dir: Path, grid: str = "B") -> list[Path]:
    """SR and TT (s) against P (probability that an object is heavy) for each (N, M) of ``grid``
    (B: versatility), as :func:`sr_tt_vs_m`. Writes ``sr_tt_vs_p.png|pdf``."""
    agg = _aggregated(results_or_agg)
    agg = agg.assign(cell=[f"N={n}, M={m}" for n, m in zip(agg["N"], agg["M"], strict=True)])
    return _sr_tt_vs(agg, grid, "P", "cell", out_dir, "sr_tt_vs_p")


def _aggregated(frame: pd.DataFrame) -> pd.DataFrame:
    from mtorch.eval.report import aggregate

    return frame if "SR_ci" in frame.columns else aggregate(frame)


X_LABELS = {"M": "M (objects)", "P": "P (probability an object is heavy)"}


def _line_style(method: str, colour) -> dict:
    """A method's line in the SR/TT figures: its colour with markers, or, for a reference (the
    oracle, which sees the masses), dashed black and labelled as the reference."""
    if method in REFERENCES:
        return {"color": "k", "marker": "", "linestyle": "--", "label": f"{method} (reference)"}
    return {"color": colour, "marker": "o", "label": method}


def _sr_tt_vs(
    agg: pd.DataFrame, grid: str, x: str, by: str, out_dir: Path, name: str
) -> list[Path]:
    rows = agg[agg["grid"] == grid]
    panels = list(dict.fromkeys(rows[by]))
    methods = list(dict.fromkeys(rows["method"]))
    fig = Figure(figsize=(max(4.5 * len(panels), 6.5), 6.5), layout="constrained")
    axes = fig.subplots(2, len(panels), squeeze=False, sharex="col")
    values = np.sort(rows[x].unique())
    # dodge the methods sideways a little so that their error bars do not hide each other
    step = np.diff(values).min() if len(values) > 1 else 1.0
    dodge = 0.04 * step * (np.arange(len(methods)) - (len(methods) - 1) / 2)
    for col, panel in enumerate(panels):
        for k, (method, colour) in enumerate(zip(methods, _colours(len(methods)), strict=True)):
            line = rows[(rows[by] == panel) & (rows["method"] == method)].sort_values(x)
            for ax, metric in zip(axes[:, col], ("SR", "TT"), strict=True):
                ax.errorbar(
                    line[x] + dodge[k],
                    line[metric],
                    yerr=sr_error(line) if metric == "SR" else line["TT_ci"].fillna(0.0),
                    **_line_style(method, colour),
                    markersize=4,
                    capsize=3,
                )
        title = f"{by} = {panel}" if by != "cell" else panel
        axes[0, col].set(
            title=f"grid {grid}, {title}", ylabel="SR (fraction of trials)", ylim=(-0.05, 1.05)
        )
        axes[1, col].set(xlabel=X_LABELS[x], ylabel="TT (s, successful trials)", xticks=values)
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
    fig.legend(
        *axes[0, 0].get_legend_handles_labels(),
        loc="outside lower center",
        ncols=min(len(methods), 4),
        title="learned: mean over training seeds ± 95% CI (SR's clipped to [0, 1])\n"
        "scripted: SR's 95% Wilson interval over the trials",
    )
    return save(fig, out_dir, name)


def wilson(successes: np.ndarray, trials: np.ndarray, z: float = 1.96) -> tuple:
    """The Wilson score interval (lower, upper) of a binomial proportion: ``successes`` of
    ``trials``, at ``z`` (1.96: 95%). Always inside [0, 1], and not empty at 0 or at ``trials``."""
    successes, trials = np.asarray(successes, float), np.asarray(trials, float)
    p = successes / trials
    centre = (p + z**2 / (2 * trials)) / (1 + z**2 / trials)
    half = z / (1 + z**2 / trials) * np.sqrt(p * (1 - p) / trials + z**2 / (4 * trials**2))
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def sr_error(rows: pd.DataFrame) -> np.ndarray:
    """Asymmetric SR error bars [2, R] (below, above the mean) inside [0, 1]: the 95% CI over
    training seeds clipped to [0, 1] for learned rows (``seeds`` > 0), the Wilson interval over
    the row's ``trials`` for scripted ones (one deterministic run: the trials are the sample)."""
    sr = rows["SR"].to_numpy(dtype=float)
    ci = rows["SR_ci"].fillna(0.0).to_numpy(dtype=float)
    low, high = np.clip(sr - ci, 0.0, 1.0), np.clip(sr + ci, 0.0, 1.0)
    scripted = rows["seeds"].to_numpy() == 0
    w_low, w_high = wilson(np.round(sr * rows["trials"].to_numpy()), rows["trials"].to_numpy())
    low, high = np.where(scripted, w_low, low), np.where(scripted, w_high, high)
    return np.maximum(np.stack([sr - low, high - sr]), 0.0)


# --------------------------------------------------------------------------------------------
# One episode
# --------------------------------------------------------------------------------------------


@torch.no_grad()
def record_episode(
    env_cfg: TransportConfig,
    policy: TensorDictModuleBase,
    seed: int,
    steps: int,
    method: str | None = None,
    train_seed: int | None = None,
    action: str | None = None,
) -> dict[str, np.ndarray]:
    """Roll ``policy`` on one scenario (``num_envs=1``, seeded ``seed``) of ``env_cfg`` (the
    method's env config, e.g. ``MethodConfig.env_config(...)``) for at most ``steps`` steps,
    stopping when it is done. Returns, with T the steps taken (index 0 is the reset state, index t
    the state after step t): ``robot_pos`` [T+1, N, 2] (m), ``object_pos`` [T+1, M, 2] (m),
    ``goals`` [M, 2] (m), ``mass`` [M] (kg), ``delivered`` [T+1, M], ``phi`` [T+1, N, M],
    ``selection`` [T+1, N], ``sends`` [T+1, N] and ``listens`` [T+1, N] (bool: d_i and σ_i of the
    period that ended there), ``dt`` (s per step), ``arena`` ([low, high], m) and ``capacity``
    (kg, one robot's load capacity: heavier objects need several robots), and for the figures'
    titles ``method``, ``train_seed`` and ``action`` (as given; None when unknown), ``seed`` (the trial seed)
    and ``cell`` ((N, M, P))."""
    env = TransportEnv(env_cfg, num_envs=1, seed=seed)
    td = env.reset()
    frames = [_frame(td)]
    for _ in range(steps):
        td = env.step(policy(td))
        frames.append(_frame(td.get("next")))
        if td.get(("next", "done")).all():
            break
        td = advance(env, td)
    episode = {key: np.stack([f[key] for f in frames]) for key in frames[0]}
    episode["goals"] = env.goals.cpu().numpy()
    episode["mass"] = td.get(("objects", "mass"))[0, :, 0].cpu().numpy()
    episode["dt"] = float(env_cfg.period)
    episode["arena"] = np.array([env_cfg.arena_low, env_cfg.arena_high])
    episode["capacity"] = float(env_cfg.capacity)
    episode["method"], episode["train_seed"], episode["seed"] = method, train_seed, seed
    episode["action"] = action
    episode["cell"] = (env_cfg.n_robots, env_cfg.n_objects, float(env_cfg.heavy_prob))
    return episode


def episode_title(episode: dict) -> str:
    """What an episode figure shows: method (training seed, how it acted), cell and trial seed, as
    far as ``episode`` records them."""
    method = episode.get("method") or "policy"
    how = []
    if episode.get("train_seed") is not None:
        how.append(f"training seed {episode['train_seed']}")
    if episode.get("action"):
        how.append(episode["action"])
    if how:
        method += f" ({', '.join(how)})"
    n, m = episode["robot_pos"].shape[1], episode["object_pos"].shape[1]
    cell = episode.get("cell")
    p = f", P={cell[2]:g}" if cell is not None else ""
    seed = f", trial seed {episode['seed']}" if episode.get("seed") is not None else ""
    return f"{method}, N={n}, M={m}{p}{seed}"


def _frame(td) -> dict[str, np.ndarray]:
    """The recorded quantities of scenario 0 of ``td``."""
    keys = {
        "robot_pos": ("agents", "position"),
        "object_pos": ("objects", "position"),
        "delivered": ("objects", "delivered"),
        "phi": ("agents", "phi"),
        "selection": ("agents", "selection"),
        "sends": ("agents", "sends"),
        "listens": ("agents", "listens"),
    }
    frame = {name: td.get(key)[0].cpu().numpy() for name, key in keys.items()}
    for name in ("delivered", "selection", "sends", "listens"):
        frame[name] = frame[name][..., 0]  # drop the trailing feature axis of 1
    return frame


def trajectories(episode: dict, out_dir: Path, name: str = "trajectories") -> list[Path]:
    """The arena with each robot's path (one colour per robot), each object's path (marker size
    and shape by mass) from its start to its goal, and the moments of priority communication on
    the robot paths: where a robot sent φ (d_i = 1) and where it listened (σ_i = 1), drawn at
    its position at the start of that period. Writes ``<name>.png|pdf``."""
    fig = Figure(figsize=(9, 7), layout="constrained")
    ax = fig.subplots()
    _arena(ax, episode)
    _objects(ax, episode)
    _robots(ax, episode)
    steps, delivered = len(episode["robot_pos"]) - 1, episode["delivered"][-1]
    ax.set(
        xlabel="x (m)",
        ylabel="y (m)",
        aspect="equal",
        title=f"{episode_title(episode)}\n{steps * episode['dt']:g} s, {delivered.sum()} of "
        f"{delivered.size} objects delivered; markers: priority communication",
    )
    ax.legend(
        handles=_legend(episode), loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small"
    )
    return save(fig, out_dir, name)


def _arena(ax, episode: dict) -> None:
    low, high = episode.get("arena", (np.nan, np.nan))
    if np.isfinite(low):
        ax.add_patch(_rectangle(low, high))
    goals = episode["goals"]
    centre = goals.mean(0)
    radius = np.linalg.norm(goals - centre, axis=1).mean()
    angle = np.linspace(0, 2 * np.pi, 200)
    ax.plot(
        centre[0] + radius * np.cos(angle),
        centre[1] + radius * np.sin(angle),
        color="0.8",
        linewidth=0.8,
        zorder=0,
    )


def _rectangle(low: float, high: float):
    from matplotlib.patches import Rectangle

    return Rectangle(
        (low, low), high - low, high - low, fill=False, linestyle=":", edgecolor="0.6", zorder=0
    )


def _mass_markers(episode: dict) -> dict[float, tuple[str, float]]:
    """Marker and area per distinct mass: a small circle for an object one robot can carry,
    a square growing with the mass for a heavy one."""
    capacity = episode.get("capacity", 1.0)
    return {
        m: ("o", 40.0) if m <= capacity else ("s", 40.0 + 30.0 * m / capacity)
        for m in sorted(set(episode["mass"].tolist()))
    }


def _objects(ax, episode: dict) -> None:
    path, goals, mass = episode["object_pos"], episode["goals"], episode["mass"]
    markers = _mass_markers(episode)
    for l in range(path.shape[1]):
        marker, size = markers[float(mass[l])]
        ax.plot(path[:, l, 0], path[:, l, 1], color="0.45", linewidth=2.5, alpha=0.5, zorder=1)
        ax.scatter(*path[0, l], marker=marker, s=size, facecolor="0.7", edgecolor="k", zorder=3)
        ax.scatter(*goals[l], marker="*", s=120, color="gold", edgecolor="k", zorder=2)
        ax.annotate(str(l), path[0, l], textcoords="offset points", xytext=(6, 6), fontsize=8)
        ax.annotate(str(l), goals[l], textcoords="offset points", xytext=(6, 6), fontsize=8)


def _robots(ax, episode: dict) -> None:
    path = episode["robot_pos"]  # [T+1, N, 2]
    start = path[:-1]  # position at the start of each period, [T, N, 2]
    sends, listens = episode["sends"][1:], episode["listens"][1:]  # gates of each period, [T, N]
    for i, colour in enumerate(_colours(path.shape[1])):
        ax.plot(path[:, i, 0], path[:, i, 1], color=colour, linewidth=1.2, zorder=4)
        ax.scatter(*path[0, i], marker="o", s=25, color=colour, zorder=5)
        ax.scatter(
            *start[sends[:, i], i].T,
            marker="^",
            s=18,
            color=colour,
            edgecolor="k",
            linewidth=0.4,
            zorder=6,
        )
        ax.scatter(
            *start[listens[:, i], i].T,
            marker="v",
            s=34,
            facecolor="none",
            edgecolor=colour,
            linewidth=0.8,
            zorder=6,
        )


def _legend(episode: dict) -> list[Line2D]:
    n = episode["robot_pos"].shape[1]
    handles = [Line2D([], [], color=c, label=f"robot {i}") for i, c in enumerate(_colours(n))]
    handles += [
        Line2D([], [], marker="o", color="0.3", linestyle="", label="robot start"),
        Line2D(
            [],
            [],
            marker="^",
            color="0.3",
            markeredgecolor="k",
            linestyle="",
            label=r"sends $\varphi_i$ ($d_i = 1$)",
        ),
        Line2D(
            [],
            [],
            marker="v",
            color="0.3",
            markerfacecolor="none",
            linestyle="",
            label=r"listens ($\sigma_i = 1$)",
        ),
        Line2D([], [], color="0.45", linewidth=2.5, alpha=0.5, label="object path"),
        Line2D(
            [],
            [],
            marker="*",
            color="gold",
            markeredgecolor="k",
            linestyle="",
            markersize=12,
            label="goal",
        ),
    ]
    for m, (marker, size) in _mass_markers(episode).items():
        handles.append(
            Line2D(
                [],
                [],
                marker=marker,
                color="0.7",
                markeredgecolor="k",
                linestyle="",
                markersize=np.sqrt(size),
                label=f"object, {m:g} kg",
            )
        )
    return handles


def priorities(
    episode: dict, out_dir: Path, times: list[int] | None = None, name: str = "priorities"
) -> list[Path]:
    """Each robot's priority vector φ_i over the objects at several steps of the episode, one
    heatmap (robots x objects) per step, delivered objects greyed out and ticked "✓", a dot on
    the object each robot selected in the period ending then. ``times`` are step indices
    (default: 4 evenly spaced interior steps). Writes ``<name>.png|pdf``."""
    phi = episode["phi"]  # [T+1, N, M]
    steps = len(phi) - 1
    if times is None:
        times = sorted(set(np.linspace(0, steps, 6).round().astype(int)[1:-1].tolist())) or [0]
    n, m = phi.shape[1:]
    cols = 2 if m > 5 and len(times) > 2 else len(times)  # keep wide heatmaps on a 2 x 2 page
    rows = -(-len(times) // cols)
    fig = Figure(
        figsize=(1.5 + cols * (0.4 * m + 0.9), rows * (0.35 * n + 1.3)), layout="constrained"
    )
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True).ravel()
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.85")
    for ax, t in zip(axes, times, strict=False):
        delivered = episode["delivered"][t]  # [M]
        shown = np.where(delivered[None, :], np.nan, phi[t])  # NaN: drawn grey
        image = ax.imshow(shown, vmin=0.0, vmax=1.0, cmap=cmap, aspect="auto")
        ax.scatter(
            episode["selection"][t],
            np.arange(n),
            marker="o",
            s=14,
            color="red",
            edgecolor="white",
            linewidth=0.5,
        )
        labels = [f"{l}✓" if delivered[l] else str(l) for l in range(m)]
        ax.set_xticks(range(m), labels, fontsize=8)
        ax.set_yticks(range(n))
        ax.set(title=f"t = {t * episode['dt']:g} s", xlabel="object l", ylabel="robot i")
    for ax in axes[len(times) :]:
        ax.set_visible(False)
    fig.suptitle(f"priorities of each robot: {episode_title(episode)}")
    fig.colorbar(
        image,
        ax=list(axes),
        label=r"priority $\varphi_i^l$ (red dot: selected; "
        "grey: delivered)",
    )
    return save(fig, out_dir, name)


def animate(
    episode: dict, out_dir: Path, name: str = "episode", max_frames: int = 60, frame_s: float = 0.15
) -> list[Path]:
    """The episode as a GIF (``<name>.gif``): robots coloured, objects grey, goals gold, at most
    ``max_frames`` frames of ``frame_s`` s each. Needs pillow; returns [] without it."""
    try:
        from PIL import Image
    except ImportError:
        return []
    robots, objects = episode["robot_pos"], episode["object_pos"]
    goals = episode["goals"]
    every = np.concatenate([goals, robots.reshape(-1, 2), objects.reshape(-1, 2)])
    limits = (every.min() - 0.5, every.max() + 0.5)  # fixed over the frames, square
    frames = []
    for t in np.unique(np.linspace(0, len(robots) - 1, max_frames).round().astype(int)):
        fig = Figure(figsize=(4, 4), layout="constrained")
        ax = fig.subplots()
        _arena(ax, episode)
        ax.scatter(*goals.T, marker="*", s=80, color="gold", edgecolor="k")
        ax.scatter(*objects[t].T, s=30 + 25 * episode["mass"], color="0.6", edgecolor="k")
        ax.scatter(*robots[t].T, s=20, c=_colours(robots.shape[1]), zorder=3)
        ax.set(
            xlim=limits,
            ylim=limits,
            aspect="equal",
            title=f"{episode.get('method') or 'policy'}, t = {t * episode['dt']:g} s",
            xlabel="x (m)",
            ylabel="y (m)",
        )
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=80)
        frames.append(Image.open(buffer).convert("P"))
    duration = int(frame_s * 1000)
    return [
        atomic_write(
            Path(out_dir) / f"{name}.gif",
            lambda tmp: frames[0].save(
                tmp,
                format="GIF",
                save_all=True,
                append_images=frames[1:],
                duration=duration,
                loop=0,
            ),
        )
    ]
