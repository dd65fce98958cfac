"""Closed-loop evaluation with NVIDIA's autonomy metric, model beside the expert.

An intervention is counted whenever the car is more than 1 m from its lane center, leaves the
road or collides; the car is then put back on the lane center (as a safety driver would) and
the run goes on. Each intervention is charged 6 s: autonomy = (1 − n · 6 s / elapsed) · 100.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivelab.driving import DriveResult, ExpertPilot, Pilot, autonomy, drive
from drivelab.sim.simulator import SimConfig, Simulator

INTERVENTION_OFFSET_M = 1.0


@dataclass
class Evaluation:
    pilot: str
    results: list[DriveResult]

    def overall(self) -> dict[str, float]:
        r = self.results
        elapsed = sum(x.elapsed_s for x in r)
        n = sum(x.interventions for x in r)
        steps = sum(x.steps for x in r)
        return {
            "tracks": len(r), "elapsed_s": elapsed, "interventions": n,
            "autonomy_pct": autonomy(n, elapsed) if elapsed > 0 else 0.0,
            "mean_track_autonomy_pct": float(np.mean([x.autonomy_pct for x in r])) if r else 0.0,
            "clean_laps": sum(x.laps_completed for x in r if x.interventions == 0),
            "lateral_rmse_m": float(np.sqrt(sum(x.rmse_offset_m ** 2 * x.steps for x in r) / max(steps, 1))),
            "max_abs_offset_m": max((x.max_abs_offset_m for x in r), default=0.0),
            "mean_speed_mph": float(sum(x.mean_speed_mph * x.steps for x in r) / max(steps, 1)),
        }

    def to_json(self) -> dict:
        return {"pilot": self.pilot, "overall": self.overall(), "per_track": [x.summary() for x in self.results]}


def evaluate_pilot(pilot: Pilot, tracks: list[int], laps: int = 1, sim_config: SimConfig | None = None, max_seconds: float | None = None,
                   progress: bool = True) -> Evaluation:
    results = []
    for t in tracks:
        sim = Simulator(t, sim_config)
        results.append(drive(sim, pilot, laps=laps, max_seconds=max_seconds, intervention_offset_m=INTERVENTION_OFFSET_M, progress=progress))
    return Evaluation(pilot.name, results)


def table(evals: list[Evaluation]) -> str:
    """Per track and overall, every pilot side by side."""
    head = f"{'track':>7s} {'pilot':>18s} {'autonomy %':>10s} {'interv.':>7s} {'clean laps':>10s} {'RMSE m':>7s} {'max|d| m':>8s} {'mph':>5s} {'time s':>7s}"
    lines = [head, "-" * len(head)]
    for i in range(len(evals[0].results)):
        for e in evals:
            r = e.results[i]
            clean = r.laps_completed if r.interventions == 0 else 0
            lines.append(f"{r.track:7d} {e.pilot[:18]:>18s} {r.autonomy_pct:10.2f} {r.interventions:7d} {clean:10d} {r.rmse_offset_m:7.3f} "
                         f"{r.max_abs_offset_m:8.3f} {r.mean_speed_mph:5.1f} {r.elapsed_s:7.1f}")
    lines.append("-" * len(head))
    for e in evals:
        o = e.overall()
        lines.append(f"{'all':>7s} {e.pilot[:18]:>18s} {o['mean_track_autonomy_pct']:10.2f} {o['interventions']:7d} {o['clean_laps']:10d} "
                     f"{o['lateral_rmse_m']:7.3f} {o['max_abs_offset_m']:8.3f} {o['mean_speed_mph']:5.1f} {o['elapsed_s']:7.1f}")
    return "\n".join(lines)


def plot_trajectory(result: DriveResult, path: Path, sim_config: SimConfig | None = None, reference: DriveResult | None = None) -> None:
    """Top-down: road edges, the driven path coloured by |d|, interventions as red crosses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from drivelab.sim.track import Track

    cfg = sim_config or SimConfig()
    tr = Track.generate(result.track, cfg.track)
    fig, ax = plt.subplots(figsize=(6, 6))
    for off in (-tr.road_half_width_m, tr.road_half_width_m):
        edge = tr.point_at(tr.s_m, off)
        ax.plot(np.append(edge[:, 0], edge[0, 0]), np.append(edge[:, 1], edge[0, 1]), color="0.4", lw=0.8)
    if reference is not None and len(reference.trajectory_xy):
        ax.plot(reference.trajectory_xy[:, 0], reference.trajectory_xy[:, 1], color="tab:green", lw=0.6, alpha=0.7, label=reference.pilot)
    xy = result.trajectory_xy
    if len(xy) > 1:
        seg = np.stack([xy[:-1], xy[1:]], axis=1)
        lc = LineCollection(seg, cmap="viridis", norm=plt.Normalize(0, 1.0), linewidths=1.6)
        lc.set_array(np.abs(result.offsets_m[:-1]))
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, fraction=0.04, label="|d| (m)")
    if result.intervention_xy:
        p = np.array(result.intervention_xy)
        ax.plot(p[:, 0], p[:, 1], "x", color="red", ms=9, mew=2, label=f"{len(p)} interventions")
    ax.plot(*tr.lane_pose(0.0)[:2], "k>", ms=8, label="start")
    ax.set_aspect("equal")
    ax.set_title(f"track {result.track}: {result.pilot}, autonomy {result.autonomy_pct:.1f} %")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _make_pilot(spec: tuple) -> Pilot:
    from drivelab.cloning.pilot import ModelPilot
    from drivelab.sim.expert import ExpertConfig

    kind, speed_mph, model_dir, backend = spec
    if kind == "expert":
        return ExpertPilot(ExpertConfig(speed_mph=speed_mph))
    return ModelPilot.load(model_dir, speed_mph=speed_mph, backend=backend)


def _eval_track(spec: tuple, track: int, laps: int, max_seconds: float | None) -> DriveResult:
    import cv2

    cv2.setNumThreads(1)  # one process per core
    return drive(Simulator(track), _make_pilot(spec), laps=laps, max_seconds=max_seconds, intervention_offset_m=INTERVENTION_OFFSET_M,
                 progress=False)


def evaluate_specs(specs: list[tuple], tracks: list[int], laps: int, max_seconds: float | None, jobs: int, progress: bool) -> list[Evaluation]:
    """Every pilot on every track; with jobs > 1 the drives run in that many processes."""
    names = [_make_pilot(s).name for s in specs]  # also fails early on a bad model folder
    if jobs <= 1:
        return [evaluate_pilot(_make_pilot(s), tracks, laps, max_seconds=max_seconds, progress=progress) for s in specs]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        futures = [[pool.submit(_eval_track, s, t, laps, max_seconds) for t in tracks] for s in specs]
        done = tqdm(total=len(specs) * len(tracks), unit="drive", desc="evaluating", disable=not progress, leave=False)
        results = []
        for row in futures:
            out = []
            for f in row:
                out.append(f.result())
                done.update(1)
            results.append(out)
        done.close()
    return [Evaluation(n, r) for n, r in zip(names, results)]


def evaluate_model(model_dir: str | os.PathLike[str], tracks: list[int], laps: int = 1, speed_mph: float = 9.0, out_dir: str | None = None,
                   expert: bool = True, max_seconds: float | None = None, progress: bool = True, backend: str = "auto",
                   jobs: int = 1) -> list[Evaluation]:
    """The model (and the expert as reference) on each track; trajectory plots into ``out_dir``."""
    specs = [("model", speed_mph, str(model_dir), backend)] + ([("expert", speed_mph, None, None)] if expert else [])
    evals = evaluate_specs(specs, tracks, laps, max_seconds, jobs, progress)
    if out_dir:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        for i, r in enumerate(evals[0].results):
            plot_trajectory(r, out / f"trajectory_track{r.track}.png", reference=evals[1].results[i] if expert else None)
    return evals


def write_json(evals: list[Evaluation], path: str | os.PathLike[str]) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps({"intervention_offset_m": INTERVENTION_OFFSET_M, "penalty_s": 6.0,
                                      "pilots": [e.to_json() for e in evals]}, indent=2))
