"""Comparing runs: learning curves (Figures 2–3), the Tables 2–3 markdown, and the plots of a generalisation sweep."""

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from sb3_adrqn.checks import (
    UsageError,
)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_generalize(rows: list[dict[str, Any]], path: Path, title: str, episodes: int) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    x = [r["observation_prob"] for r in rows]
    y = np.array([r["mean_reward"] for r in rows])
    s = np.array([r["std_reward"] for r in rows])
    ax.plot(x, y, marker="o", label="mean test score (greedy)")
    ax.fill_between(x, y - s, y + s, alpha=0.2, label=f"± std over {episodes} episode{'s' if episodes != 1 else ''}")
    ax.set_xlabel("observation probability (1 − flicker)")
    ax.set_ylabel("test score")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _evaluation_curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(timesteps, mean greedy score) of a run's periodic evaluations, or ``None`` without them."""
    evaluations = run_dir / "evaluations.npz"
    if not evaluations.exists():
        return None
    data = np.load(evaluations)
    return data["timesteps"], data["results"].mean(axis=1)


def _training_curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(timesteps, training-episode returns smoothed over 10 episodes) from a run's Monitor logs, or ``None``."""
    from stable_baselines3.common.monitor import LoadMonitorResultsError, load_results
    from stable_baselines3.common.results_plotter import ts2xy

    try:
        frame = load_results(str(run_dir / "monitor"))
    except (LoadMonitorResultsError, OSError, ValueError):
        return None
    if len(frame) == 0:
        return None
    x, y = ts2xy(frame, "timesteps")
    return x, _smooth(y)


def complete_runs(run_dirs: list[str | Path]) -> dict[Path, dict[str, Any]]:
    """
    The run folders of ``run_dirs`` that hold a finished run, each with its ``results.json``; each incomplete one is
    skipped with a warning naming it. A path that does not exist is a :class:`UsageError`.
    """
    complete: dict[Path, dict[str, Any]] = {}
    for run in map(Path, run_dirs):
        if not run.is_dir():
            raise UsageError(f"run folder {run} not found")
        try:
            meta = json.loads((run / "results.json").read_text())
            if not isinstance(meta, dict) or not {"env", "flicker", "algo", "mean_reward"} <= set(meta):
                raise ValueError("fields missing")
        except (OSError, ValueError) as exc:
            warnings.warn(f"skipping {run}: no complete results.json (an unfinished or failed run?): {exc}", stacklevel=2)
            continue
        complete[run] = meta
    if not complete:
        raise UsageError("no complete run folder to compare (each needs the results.json that train writes at its end)")
    return complete


def _band(ax: Any, curves: list[tuple[np.ndarray, np.ndarray]], label: str, points: int) -> None:
    """Mean ± std of curves on the steps that every curve covers (no line before the last first point)."""
    first, last = max(float(x[0]) for x, _ in curves), min(float(x[-1]) for x, _ in curves)
    if last < first:  # curves that do not overlap: nothing common to average
        return
    grid = np.linspace(first, last, points) if last > first else np.array([first])
    ys = np.array([np.interp(grid, x, y) for x, y in curves])
    n = len(curves)
    line = ax.plot(
        grid,
        ys.mean(axis=0),
        marker="o" if grid.size == 1 else None,
        label=f"{label}: mean ± std over {n} seeds" if n > 1 else f"{label}: 1 seed",
    )[0]
    if n > 1:
        ax.fill_between(
            grid, ys.mean(axis=0) - ys.std(axis=0), ys.mean(axis=0) + ys.std(axis=0), alpha=0.2, color=line.get_color()
        )


def compare(run_dirs: list[str | Path], output: str | Path = "compare", points: int = 50) -> str:
    """
    Paper Figures 2–3 and Tables 2–3: learning curves of several runs grouped by env, flicker and variant in
    ``compare.png`` — greedy periodic evaluations (when the runs have them) and ε-greedy training returns on separate
    panels, mean ± std over seeds — and a markdown table of the final test scores (mean ± std over seeds) in
    ``compare.md``. Incomplete run folders are skipped with a warning.

    :return: The markdown table.
    """
    plt = _pyplot()
    groups: dict[tuple[str, float, str], list[Path]] = {}
    metas = complete_runs(run_dirs)
    for run, meta in metas.items():
        groups.setdefault((meta["env"], meta["flicker"], meta["algo"]), []).append(run)
    settings = sorted({(env, flicker) for env, flicker, _ in groups})
    panels = (
        ("greedy evaluations", "mean greedy score", _evaluation_curve),
        ("training episodes (ε-greedy), smoothed over 10 episodes", "episode return", _training_curve),
    )
    fig, axes = plt.subplots(2, len(settings), figsize=(5.5 * len(settings), 7), squeeze=False)
    for column, (env, flicker) in enumerate(settings):
        members = sorted(
            (algo, runs) for (g_env, g_flicker, algo), runs in groups.items() if (g_env, g_flicker) == (env, flicker)
        )
        names = ", ".join(algo.upper() for algo, _ in members)
        for row, (panel, ylabel, read_curve) in enumerate(panels):
            ax = axes[row][column]
            drawn = False
            for algo, runs in members:
                curves = [curve for curve in map(read_curve, runs) if curve is not None and len(curve[0])]
                if curves:
                    _band(ax, curves, algo.upper(), points)
                    drawn = True
            ax.set_title(f"{names} on {env}, flicker {flicker:g}\n{panel}", fontsize=8)
            ax.set_xlabel("timesteps")
            ax.set_ylabel(ylabel)
            if drawn:
                ax.legend(fontsize=7)
            else:
                ax.text(
                    0.5,
                    0.5,
                    "no data (train with --eval-freq N)" if row == 0 else "no data",
                    ha="center",
                    va="center",
                    transform=ax.transAxes,
                    fontsize=8,
                )
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out / "compare.png", dpi=100)
    plt.close(fig)

    algos = [a for a in ("drqn", "ddrqn", "adrqn") if any(g[2] == a for g in groups)]
    lines = [
        "| game | setting | " + " | ".join(f"{a.upper()} (±std)" for a in algos) + " |",
        "|---|---|" + "---|" * len(algos),
    ]
    for env, flicker in settings:
        cells = []
        for algo in algos:
            runs = groups.get((env, flicker, algo), [])
            scores = [metas[r]["mean_reward"] for r in runs]
            cells.append(f"{np.mean(scores):.1f} (±{np.std(scores):.1f}), n={len(scores)}" if scores else "—")
        setting = "full" if flicker == 0 else f"flicker {flicker:g}"
        lines.append(f"| {env} | {setting} | " + " | ".join(cells) + " |")
    table = "\n".join(lines) + "\n"
    (out / "compare.md").write_text(table)
    return table


def _smooth(y: np.ndarray, window: int = 10) -> np.ndarray:
    if len(y) < window:
        return np.asarray(y, dtype=float)
    kernel = np.ones(window) / window
    head = np.cumsum(y[: window - 1]) / np.arange(1, window)
    return np.concatenate([head, np.convolve(y, kernel, mode="valid")])
