"""Figures of recorded episodes, in the style of the seed paper's: paths in the workspace with the
specification's regions, the fixed obstacle and each episode's circular obstacles; and beside them
the online monitor's interval over time (or, without monitor data, each episode's robustness)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from ..errors import input_error
from ..traces.mcap import Recording, mcap_error, read_recording

__all__ = ["plot_recording", "plot_file"]


def plot_recording(rec: Recording, output: Path, episodes: tuple[int, ...] | None = None,
                   max_episodes: int = 200) -> int:
    """Write the figure to ``output``; return the number of episodes drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    scenario = rec.scenario
    summaries = rec.episode_summaries()
    state_eps = sorted({m["episode"] for _, m in rec.decoded("/stlc/state")})
    ids = [e for e in state_eps if episodes is None or e in episodes][:max_episodes]
    if not ids:
        raise mcap_error("no episode to plot" + (f" among {', '.join(map(str, episodes))}" if episodes else ""),
                     rec.path)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 5), gridspec_kw={"width_ratios": [1, 1.2]})
    for region in scenario.get("regions", []):
        x1, x2, y1, y2 = region["box"]
        obstacle = region.get("kind") == "obstacle"
        ax.add_patch(Rectangle((x1, y1), x2 - x1, y2 - y1, facecolor="0.35" if obstacle else "tab:green",
                               alpha=0.8 if obstacle else 0.35, edgecolor="k", lw=0.8))
        ax.text((x1 + x2) / 2, (y1 + y2) / 2, region.get("name", ""), ha="center", va="center",
                color="w" if obstacle else "k", fontsize=11, weight="bold")
    safe = scenario.get("safe_set")
    if safe:
        ax.add_patch(Circle(safe["center"], safe["radius"], facecolor="none", edgecolor="tab:green", lw=1.5))
    cmap = plt.get_cmap("viridis")
    has_monitor = bool(rec.raw.get("/stlc/monitor"))
    for i, eid in enumerate(ids):
        color = cmap(i / max(1, len(ids) - 1))
        for o in summaries.get(eid, {}).get("obstacles", []):
            ax.add_patch(Circle(o["center"], o["radius"], facecolor="tab:red", alpha=0.25, edgecolor="tab:red"))
        steps = rec.steps("/stlc/state", eid)
        xs = [s.get("x", math.nan) for s in steps]
        ys = [s.get("y", math.nan) for s in steps]
        ax.plot(xs, ys, "-", color=color, lw=1.2, marker=".", ms=3)
        if xs:
            ax.plot(xs[0], ys[0], "o", color=color, ms=4)
        if has_monitor:
            mon = rec.steps("/stlc/monitor", eid)
            k = [m["step"] for m in mon]
            lower = [m["lower"] if m["lower"] is not None else math.nan for m in mon]
            upper = [m["upper"] if m["upper"] is not None else math.nan for m in mon]
            ax2.fill_between(k, lower, upper, color=color, alpha=0.25, step="post")
            ax2.plot(k, lower, color=color, lw=0.8)
            ax2.plot(k, upper, color=color, lw=0.8, ls="--")
    workspace = scenario.get("workspace")
    if workspace:
        ax.set_xlim(workspace[0], workspace[1])
        ax.set_ylim(workspace[2], workspace[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(f"{len(ids)} episode(s)" + (f": {scenario['name']}" if scenario.get("name") else ""))
    if has_monitor:
        ax2.axhline(0, color="k", lw=0.8)
        ax2.set_xlabel("step")
        ax2.set_ylabel("robustness interval (monitor)")
        ax2.set_title("online monitor: lower (solid) and upper (dashed) bounds")
    else:
        semantics = sorted({s for e in ids for s in summaries.get(e, {}).get("robustness", {})})
        for j, sem in enumerate(semantics):
            values = [summaries.get(e, {}).get("robustness", {}).get(sem) for e in ids]
            ax2.bar([i + j / (len(semantics) + 1) for i in range(len(ids))],
                    [math.nan if v is None else v for v in values], width=1 / (len(semantics) + 1), label=sem)
        ax2.axhline(0, color="k", lw=0.8)
        ax2.set_xlabel("episode")
        ax2.set_ylabel("robustness")
        ax2.set_title("final robustness per episode")
        if semantics:
            ax2.legend()
    fig.tight_layout()
    fig.savefig(output, dpi=120)
    plt.close(fig)
    return len(ids)


def plot_file(recording: str, output: str, *, episodes: tuple[int, ...] | None = None, force: bool = False,
              warn: Callable[[str], None] = lambda note: None) -> int:
    """Draw the recording's episodes to ``output`` (refused if it exists, unless ``force``)."""
    if Path(output).exists() and not force:
        raise input_error("exists; pass --force to overwrite it", output)
    rec = read_recording(recording)
    for note in rec.warnings:
        warn(note)
    return plot_recording(rec, Path(output), episodes=episodes)
