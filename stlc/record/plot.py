"""Figures of recorded episodes, in the style of the seed paper's: paths in the workspace with the
specification's regions, the fixed obstacle and each episode's circular obstacles; and beside them
the online monitor's interval over time (or, without monitor data, each episode's robustness)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import input_error
from ..monitor.files import CheckedTrace, CheckReport
from ..traces.mcap import Recording, mcap_error, read_recording

__all__ = ["plot_recording", "plot_file", "plot_checked", "workspace_of"]


def _numbers(value: Any, count: int) -> list[float] | None:
    """``value`` as ``count`` finite numbers, else None."""
    if not isinstance(value, list) or len(value) != count:
        return None
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        return None
    return [float(v) for v in value]


def _disc(value: Any) -> tuple[list[float], float] | None:
    """A ``{"center": [x, y], "radius": r}`` object with finite numbers and r > 0, else None."""
    if not isinstance(value, dict):
        return None
    center, radius = _numbers(value.get("center"), 2), value.get("radius")
    if center is None or not isinstance(radius, (int, float)) or not (0 < radius < math.inf):
        return None
    return center, float(radius)


def workspace_of(rec: Recording, warn: Callable[[str], None]) -> dict[str, Any]:
    """The scenario attachment as the figure draws it: regions with four finite box bounds, the safe
    set and the workspace; what does not have that form is left out with one warning naming it."""
    data = rec.attachments.get("scenario.json")
    if data is None:
        return {"regions": [], "safe_set": None, "workspace": None, "name": ""}
    try:
        scenario = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        scenario = None
    if not isinstance(scenario, dict):
        warn(f"{rec.path}: the scenario attachment is not a JSON object; the figure has no workspace")
        return {"regions": [], "safe_set": None, "workspace": None, "name": ""}
    problems: list[str] = []
    regions = []
    raw_regions = scenario.get("regions", [])
    for i, region in enumerate(raw_regions if isinstance(raw_regions, list) else []):
        box = _numbers(region.get("box"), 4) if isinstance(region, dict) else None
        if box is None:
            problems.append(f"regions[{i}] has no 'box' of four finite numbers")
            continue
        regions.append({"box": box, "obstacle": region.get("kind") == "obstacle", "name": str(region.get("name", ""))})
    if not isinstance(raw_regions, list):
        problems.append("'regions' is not a list")
    safe = scenario.get("safe_set")
    if safe is not None and _disc(safe) is None:
        problems.append("'safe_set' is not a disc (center [x, y], radius > 0)")
    workspace = scenario.get("workspace")
    if workspace is not None and _numbers(workspace, 4) is None:
        problems.append("'workspace' is not four finite numbers")
    if problems:
        warn(f"{rec.path}: the scenario attachment is malformed ({'; '.join(problems)}); drawn without those parts")
    name = scenario.get("name")
    return {"regions": regions, "safe_set": _disc(safe), "workspace": _numbers(workspace, 4),
            "name": name if isinstance(name, str) else ""}


def _bound(value: Any) -> float:
    """A monitor bound as drawn: a finite number, else NaN (unbounded or not a number)."""
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan


def plot_recording(rec: Recording, output: Path, episodes: tuple[int, ...] | None = None,
                   max_episodes: int = 200, warn: Callable[[str], None] = lambda note: None) -> int:
    """Write the figure to ``output``; return the number of episodes drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    scenario = workspace_of(rec, warn)
    summaries = rec.episode_summaries()
    state_eps = sorted({m["episode"] for _, m in rec.decoded("/stlc/state")
                        if isinstance(m.get("episode"), int) and not isinstance(m.get("episode"), bool)})
    ids = [e for e in state_eps if episodes is None or e in episodes][:max_episodes]
    if not ids:
        hint = "" if rec.is_stlc else ("; the file is not an stlc recording: to draw its signals with a spec's "
                                       "robustness under them, give --check SPEC.stl")
        raise mcap_error("no episode to plot" + (f" among {', '.join(map(str, episodes))}" if episodes else "")
                         + hint, rec.path)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 5), gridspec_kw={"width_ratios": [1, 1.2]})
    for region in scenario["regions"]:
        x1, x2, y1, y2 = region["box"]
        obstacle = region["obstacle"]
        ax.add_patch(Rectangle((x1, y1), x2 - x1, y2 - y1, facecolor="0.35" if obstacle else "tab:green",
                               alpha=0.8 if obstacle else 0.35, edgecolor="k", lw=0.8))
        ax.text((x1 + x2) / 2, (y1 + y2) / 2, region["name"], ha="center", va="center",
                color="w" if obstacle else "k", fontsize=11, weight="bold")
    if scenario["safe_set"]:
        center, radius = scenario["safe_set"]
        ax.add_patch(Circle(center, radius, facecolor="none", edgecolor="tab:green", lw=1.5))
    cmap = plt.get_cmap("viridis")
    has_monitor = bool(rec.raw.get("/stlc/monitor"))
    for i, eid in enumerate(ids):
        color = cmap(i / max(1, len(ids) - 1))
        obstacles = summaries.get(eid, {}).get("obstacles", [])
        for disc in map(_disc, obstacles if isinstance(obstacles, list) else []):
            if disc is not None:
                ax.add_patch(Circle(disc[0], disc[1], facecolor="tab:red", alpha=0.25, edgecolor="tab:red"))
        steps = rec.steps("/stlc/state", eid)
        xs = [_bound(s.get("x")) for s in steps]
        ys = [_bound(s.get("y")) for s in steps]
        ax.plot(xs, ys, "-", color=color, lw=1.2, marker=".", ms=3)
        if xs:
            ax.plot(xs[0], ys[0], "o", color=color, ms=4)
        if has_monitor:
            mon = rec.steps("/stlc/monitor", eid)
            k = [m["step"] for m in mon]
            lower = [_bound(m.get("lower")) for m in mon]
            upper = [_bound(m.get("upper")) for m in mon]
            ax2.fill_between(k, lower, upper, color=color, alpha=0.25, step="post")
            ax2.plot(k, lower, color=color, lw=0.8)
            ax2.plot(k, upper, color=color, lw=0.8, ls="--")
    workspace = scenario["workspace"]
    if workspace:
        ax.set_xlim(workspace[0], workspace[1])
        ax.set_ylim(workspace[2], workspace[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(f"{len(ids)} episode(s)" + (f": {scenario['name']}" if scenario["name"] else ""))
    if has_monitor:
        ax2.axhline(0, color="k", lw=0.8)
        ax2.set_xlabel("step")
        ax2.set_ylabel("robustness interval (monitor)")
        ax2.set_title("online monitor: lower (solid) and upper (dashed) bounds")
    else:
        robustness = {e: summaries.get(e, {}).get("robustness") for e in ids}
        robustness = {e: r if isinstance(r, dict) else {} for e, r in robustness.items()}
        semantics = sorted({str(s) for r in robustness.values() for s in r})
        for j, sem in enumerate(semantics):
            values = [_bound(robustness[e].get(sem)) for e in ids]
            ax2.bar([i + j / (len(semantics) + 1) for i in range(len(ids))], values,
                    width=1 / (len(semantics) + 1), label=sem)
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
    return plot_recording(rec, Path(output), episodes=episodes, warn=warn)


def plot_checked(report: CheckReport, checked: list[CheckedTrace], output: str, *, force: bool = False) -> int:
    """A trace without episodes (any recording, a CSV file): each signal the spec reads over time,
    and under them the spec's robustness signal, with the step that decides the verdict marked.
    Several traces (episodes) are drawn over each other. Returns the number of traces drawn."""
    if Path(output).exists() and not force:
        raise input_error("exists; pass --force to overwrite it", output)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(checked[0].reads)
    fig, axes = plt.subplots(len(names) + 1, 1, figsize=(9, 1.8 * (len(names) + 1) + 0.6), sharex=True,
                             squeeze=False)
    axes = axes[:, 0]
    seconds = all(c.trace.time is not None for c in checked)
    for c in checked:
        trace = c.trace
        t = trace.time - trace.time[0] if seconds else np.arange(trace.samples, dtype=np.float64)
        label = c.result.label
        for ax, name in zip(axes, names):
            ax.plot(t, trace.column(name), lw=1.0, label=label)
            ax.set_ylabel(name)
        axes[-1].plot(t[: c.signal.size], c.signal, lw=1.2, marker="." if c.signal.size < 200 else None, label=label)
        why = c.result.explanation
        if why is not None and why.step < t.size:
            for ax, name in zip(axes, names):
                if name in dict(why.signals):
                    ax.plot([t[why.step]], [dict(why.signals)[name]], "o", color="tab:red", ms=5)
            axes[-1].axvline(t[why.step], color="tab:red", lw=0.8, ls=":")
    axes[-1].axhline(0, color="k", lw=0.8)
    axes[-1].set_ylabel(f"robustness\n({report.semantics})")
    axes[-1].set_xlabel("time (s)" if seconds else "step")
    first = checked[0].result
    value = (f"robustness {first.lower:.4g}" if first.lower == first.upper
             else f"robustness in [{first.lower:.4g}, {first.upper:.4g}]")
    title = f"{report.spec}: {first.verdict}, {value}" if len(checked) == 1 else (
        f"{report.spec}: {sum(c.result.satisfied for c in checked)} of {len(checked)} satisfied")
    if len(checked) == 1 and first.explanation is not None:
        title += f"; decided by {first.explanation.counted} (red)"
    axes[0].set_title(title, fontsize=10)
    if len(checked) > 1 and len(checked) <= 10:
        axes[-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(output, dpi=120)
    plt.close(fig)
    return len(checked)
