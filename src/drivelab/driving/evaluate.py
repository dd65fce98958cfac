"""Closed-loop evaluation of any pilots side by side, with NVIDIA's autonomy metric.

Every pilot drives every track under the same :class:`InterventionRule` (1 m from the lane
center, off road or a collision; re-centred; 6 s each) in the same world and scenario, so the
expert, a cloned network and an RL agent land in one table.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np

from drivelab._io import atomic_write_text
from drivelab.driving.backends import Backend, InProcess, backend_for, run_episodes
from drivelab.driving.episodes import BuiltPilot, Episode
from drivelab.driving.interventions import InterventionRule
from drivelab.driving.loop import DriveResult
from drivelab.driving.pilots import PilotSpec
from drivelab.driving.results import Evaluation, unique_names
from drivelab.sim.simulator import SimConfig
from drivelab.types import Pilot

__all__ = ["Evaluation", "evaluate", "plot_summary", "plot_trajectory", "table", "unique_names", "write_json"]


def evaluate(
    specs: Sequence[PilotSpec | Pilot],
    tracks: Sequence[int],
    laps: int = 1,
    sim_config: SimConfig | None = None,
    max_seconds: float | None = None,
    jobs: int = 1,
    progress: bool = True,
    rule: InterventionRule | None = None,
    backend: Backend | None = None,
) -> list[Evaluation]:
    """Every pilot on every track (the world and scenario of ``sim_config``), under the same ``rule``.

    ``specs``: pilot recipes (:func:`~drivelab.driving.pilots.pilot_spec`), or pilot objects (in this process only).
    The drives run on ``backend`` (:mod:`drivelab.driving.backends`; default: ``jobs`` local processes, or this
    process for ``jobs=1``, where each track's world is built once for all the pilots). A bad pilot folder fails
    here, before any drive.
    """
    rule = rule or InterventionRule()
    backend = backend or backend_for(jobs)
    names = unique_names(specs)
    recipes = pilot_recipes(specs, backend)
    episodes = [
        Episode(r, t, n, sim_config, laps=laps, max_seconds=max_seconds, rule=rule)
        for t in tracks
        for r, n in zip(recipes, names, strict=True)
    ]
    done = run_episodes(episodes, backend, progress=progress, desc="evaluating")
    k = len(specs)
    return [Evaluation(n, [done[j * k + i].drive for j in range(len(tracks))], rule) for i, n in enumerate(names)]


def pilot_recipes(specs: Sequence[PilotSpec | Pilot], backend: Backend) -> list:
    """The episodes' pilot recipes of ``specs`` on ``backend``: in this process each pilot is built once (objects too);
    elsewhere only folder recipes travel, each built here first, so that a bad folder fails before any drive."""
    if isinstance(backend, InProcess):
        return [BuiltPilot(backend.runner.pilot(s)) if isinstance(s, PilotSpec) else BuiltPilot(s) for s in specs]
    if any(not isinstance(s, PilotSpec) for s in specs):
        raise ValueError(f"pilot objects are evaluated in this process; give PilotSpec recipes to drive on {backend.name}")
    for s in specs:
        s.build()  # type: ignore[union-attr]  # fails early, in this process, on a bad folder
    return list(specs)


def table(evals: list[Evaluation]) -> str:
    """Per track and overall, every pilot side by side."""
    width = max([18] + [len(e.pilot) for e in evals])
    head = (
        f"{'track':>7s} {'pilot':>{width}s} {'autonomy %':>10s} {'interv.':>7s} {'clean laps':>10s} {'RMSE m':>7s} {'max|d| m':>8s} "
        f"{'mph':>5s} {'time s':>7s}"
    )
    lines = [head, "-" * len(head)]
    for i in range(len(evals[0].results)):
        for e in evals:
            r = e.results[i]
            lines.append(
                f"{r.track:7d} {e.pilot:>{width}s} {r.autonomy_pct:10.2f} {r.interventions:7d} {r.clean_laps:10d} {r.rmse_offset_m:7.3f} "
                f"{r.max_abs_offset_m:8.3f} {r.mean_speed_mph:5.1f} {r.elapsed_s:7.1f}"
            )
    lines.append("-" * len(head))
    for e in evals:
        o = e.overall()
        lines.append(
            f"{'all':>7s} {e.pilot:>{width}s} {o['mean_track_autonomy_pct']:10.2f} {o['interventions']:7d} {o['clean_laps']:10d} "
            f"{o['lateral_rmse_m']:7.3f} {o['max_abs_offset_m']:8.3f} {o['mean_speed_mph']:5.1f} {o['elapsed_s']:7.1f}"
        )
    return "\n".join(lines)


def write_json(evals: list[Evaluation], path: str | os.PathLike[str], sim_config: SimConfig | None = None) -> None:
    rule = evals[0].rule if evals else InterventionRule()
    doc = {
        "intervention_offset_m": rule.offset_m,
        "penalty_s": rule.penalty_s,
        "stall_s": rule.stall_s,
        "stall_progress_m": rule.stall_progress_m,
        "pilots": [e.to_json() for e in evals],
    }
    if sim_config is not None:
        doc["world"] = asdict(sim_config.world)
        doc["scenario"] = asdict(sim_config.scenario)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(doc, indent=2))


def plot_trajectory(results: Sequence[DriveResult], path: str | os.PathLike[str], sim_config: SimConfig | None = None) -> None:
    """Top-down view of one track: road edges; the first pilot's path coloured by |d|, the others as thin lines,
    the first pilot's interventions as crosses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from drivelab.sim.track import Track

    cfg = sim_config or SimConfig()
    main, others = results[0], results[1:]
    tr = Track.generate(main.track, cfg.track)
    fig, ax = plt.subplots(figsize=(6, 6.3), layout="constrained")
    for off in (-tr.road_half_width_m, tr.road_half_width_m):
        edge = tr.point_at(tr.s_m, off)
        ax.plot(np.append(edge[:, 0], edge[0, 0]), np.append(edge[:, 1], edge[0, 1]), color="0.4", lw=0.8)
    for r, color in zip(others, ("tab:green", "tab:orange", "tab:purple", "tab:brown"), strict=False):
        if len(r.trajectory_xy):
            ax.plot(r.trajectory_xy[:, 0], r.trajectory_xy[:, 1], color=color, lw=0.6, alpha=0.7, label=r.pilot)
    xy = main.trajectory_xy
    if len(xy) > 1:
        seg = np.stack([xy[:-1], xy[1:]], axis=1)
        lc = LineCollection(seg, cmap="viridis", norm=plt.Normalize(0, 1.0), linewidths=1.6)
        lc.set_array(np.abs(main.offsets_m[:-1]))
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, fraction=0.04, label=f"|d| (m) of {main.pilot}")
    if main.intervention_xy:
        p = np.array(main.intervention_xy)
        ax.plot(p[:, 0], p[:, 1], "x", color="red", ms=9, mew=2, label=f"{len(p)} intervention{'s' if len(p) > 1 else ''}")
    ax.plot(*tr.lane_pose(0.0)[:2], "k>", ms=8, label="start")
    ax.set_aspect("equal")
    ax.set_title(f"track {main.track}: {main.pilot}, autonomy {main.autonomy_pct:.1f} %", fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=2, fontsize=8)  # under the map, not over the road
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_summary(evals: list[Evaluation], path: str | os.PathLike[str]) -> None:
    """One plot of several pilots: autonomy and lateral RMSE per track, side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tracks = [r.track for r in evals[0].results]
    x = np.arange(len(tracks))
    w = 0.8 / len(evals)
    width_in = max(6.0, 0.45 * len(tracks) + 2)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(width_in, 6.5), sharex=True, layout="constrained")
    for k, e in enumerate(evals):
        o = e.overall()
        label = f"{e.pilot}: {o['mean_track_autonomy_pct']:.1f} %, {o['lateral_rmse_m']:.3f} m"
        a1.bar(x + k * w, [r.autonomy_pct for r in e.results], w, label=label)
        a2.bar(x + k * w, [r.rmse_offset_m for r in e.results], w)
    a1.set_ylabel("autonomy %")
    a1.set_ylim(0, 105)
    a2.set_ylabel("lateral RMSE (m)")
    a2.set_xticks(x + 0.4 - w / 2, [str(t) for t in tracks], rotation=60, fontsize=8)
    a2.set_xlabel("track")
    # one legend under the plots, with each pilot's figures over all tracks: inside, it would cover bars
    fig.legend(loc="outside lower center", ncol=max(1, min(len(evals), int(width_in // 3.5))), fontsize=8, title="over all tracks")
    a1.set_title("Per track: autonomy (NVIDIA: 6 s per intervention) and lateral RMSE", fontsize=10)
    fig.savefig(path, dpi=100)
    plt.close(fig)
