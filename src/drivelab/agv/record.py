"""Recordings for cloning an avoiding driver: the avoiding expert over obstacle scenarios, in the Udacity format.

:func:`record_scenarios` drives ``expert-avoid`` (ground truth: it passes, stops, follows) over
tracks × named scenarios × scenario seeds and appends every drive to one recording folder
(``driving_log.csv``, ``IMG/``, ``drivelab.json``, and ``obstacles.csv`` with the nearest in-path
obstacle of each row) that ``drivelab train`` reads as any other. Only training tracks
(< 10000) and training scenario seeds (< 10000) are accepted: the held-out ones grade the pilot.
The logged command is the expert's clean label, so steering noise makes recovery data.

With ``pilot``, another pilot drives (a camera pilot from ``drivelab agv train-pilot``) and the
avoiding expert only labels each frame with what it would do from there (DAgger: the states the
cloned pilot gets itself into — a late or weak swerve, a stop too close behind a car — with the
expert's way out). Training on both recordings is one DAgger iteration.
"""

from __future__ import annotations

import os
import time
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path

import numpy as np

from drivelab.driving.backends import Backend
from drivelab.driving.episodes import Episode, PartRecipe, PilotRecipe
from drivelab.driving.parts import AvoidingExpertLabelRecipe, RecordingRecipe
from drivelab.driving.pilots import ExpertSpec, PilotSpec
from drivelab.driving.record import record_episodes
from drivelab.driving.scenario_metrics import route_time_limit_s
from drivelab.errors import ConfigError, FileFormatError, MissingFileError
from drivelab.sim.camera import select_cameras
from drivelab.sim.expert import ExpertConfig
from drivelab.sim.scenario import HELDOUT_SCENARIO_SEED_START, Scenario, ScenarioConfig, scenario_info
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.track import Track, TrackConfig
from drivelab.types import MPH_TO_MPS

HELDOUT_TRACK_START = 10000  #: tracks from here on are held out (as the cloning benchmarks use them)


def check_training_split(tracks: Sequence[int], seeds: Sequence[int], what: str = "recording") -> None:
    """Refuse held-out tracks or scenario seeds for training data (they grade the pilots)."""
    bad_t = [t for t in tracks if t >= HELDOUT_TRACK_START]
    bad_s = [s for s in seeds if s >= HELDOUT_SCENARIO_SEED_START]
    if bad_t:
        raise ConfigError(
            f"{what}: tracks {bad_t[:5]} are held out (>= {HELDOUT_TRACK_START}); train on tracks 0-{HELDOUT_TRACK_START - 1}"
        )
    if bad_s:
        raise ConfigError(
            f"{what}: scenario seeds {bad_s[:5]} are held out (>= {HELDOUT_SCENARIO_SEED_START}); "
            f"train on seeds 0-{HELDOUT_SCENARIO_SEED_START - 1}"
        )
    if not tracks or not seeds:
        raise ConfigError(f"{what}: give at least one track and one scenario seed")


def scenario_drives(
    tracks: Sequence[int], scenarios: Sequence[str], seeds: Sequence[int], sim_config: SimConfig | None, desc: str, progress: bool
) -> Iterator[tuple[Simulator, str, int, Scenario, float]]:
    """Every drive of tracks × scenarios × seeds, with a progress bar: (simulator — one per track —, scenario name,
    scenario seed, the scenario on that track, its route length in m)."""
    return listed_drives([(t, n, s) for t in tracks for n in scenarios for s in seeds], sim_config, desc, progress)


def listed_drives(
    drives: Sequence[tuple[int, str, int]], sim_config: SimConfig | None, desc: str, progress: bool
) -> Iterator[tuple[Simulator, str, int, Scenario, float]]:
    """The drives (track, scenario name, scenario seed) in order, as :func:`scenario_drives` gives them (a simulator is
    built again only where the track changes)."""
    from tqdm import tqdm

    sim: Simulator | None = None
    with tqdm(total=len(drives), unit="drive", desc=desc, disable=not progress) as bar:
        for t, name, seed in drives:
            if sim is None or sim.track_seed != t:
                sim = Simulator(t, sim_config)
            sc = ScenarioConfig(name, seed).build(sim.track)
            yield sim, name, seed, sc, sc.route_m or sim.track.length_m
            bar.update(1)


#: the training tracks :func:`bend_drives` chooses from (none of the recipe's, which are 0-22)
BEND_POOL_TRACKS = range(100, 400)
#: the scenario seeds it chooses from, per track and scenario
BEND_POOL_SEEDS = range(200)


def approach_curvature_inv_m(track: Track, scenario: Scenario, span_m: float = 15.0) -> float:
    """How tightly the road bends on the way to the scenario's standing obstacles: the largest, over them, of the mean
    absolute lane curvature (1/m) over the ``span_m`` of road before each; 0 where none stands."""
    best = 0.0
    for o in scenario.obstacles:
        if o.speed_mps == 0.0:
            s = np.linspace(o.s_m - span_m, o.s_m, 16) % track.length_m
            best = max(best, float(np.abs(track.lane_curvature_inv_m(s)).mean()))
    return best


@dataclass(frozen=True)
class BendDrive:
    """One drive of :func:`bend_drives`."""

    track: int
    scenario: str
    seed: int
    approach_curvature_inv_m: float  #: of :func:`approach_curvature_inv_m`


def bend_drives(
    count: int,
    scenarios: Sequence[str],
    pool: Sequence[int] = BEND_POOL_TRACKS,
    seeds: Sequence[int] = BEND_POOL_SEEDS,
    skip: Collection[int] = (),
    track_config: TrackConfig | None = None,
    progress: bool = True,
) -> list[BendDrive]:
    """Drives whose obstacles stand just after the tightest bends of their tracks, which obstacles drawn anywhere on the
    route seldom do (on the recipe's tracks 0-9 no approach bent more than 0.028 1/m; the camera warning's late leads on
    the held-out tracks were on the approaches that bent most, 0.037-0.046). The ``count`` tracks of ``pool`` (less
    ``skip``) where a box stands after the tightest bend, over 40 seeds of ``lane_box``; on each, per scenario with
    standing obstacles, the seed of ``seeds`` whose approach bends most (ties: the first). In that order."""
    from tqdm import tqdm

    check_training_split(pool, seeds, "bend drives")
    if count < 1:
        raise ConfigError(f"bend drives: count must be >= 1, got {count}")
    candidates = [t for t in pool if t not in skip]
    if len(candidates) < count:
        raise ConfigError(f"bend drives: {count} tracks asked, the pool has {len(candidates)} (less the tracks skipped)")

    def approach(track: Track, name: str, seed: int) -> float:
        return approach_curvature_inv_m(track, ScenarioConfig(name, seed).build(track))

    def box_bend(t: int) -> float:
        track = Track.generate(t, track_config)
        return max(approach(track, "lane_box", s) for s in seeds[:40])

    bar = tqdm(candidates, unit="track", desc="choosing bend tracks", disable=not progress)
    score = {t: box_bend(t) for t in bar}
    out = []
    for t in sorted(candidates, key=score.__getitem__, reverse=True)[:count]:  # stable: ties in the pool's order
        track = Track.generate(t, track_config)
        for name in scenarios:
            best = {s: approach(track, name, s) for s in seeds}
            s = max(best, key=best.__getitem__)  # ties: the first of the seeds
            if best[s] > 0.0:
                out.append(BendDrive(t, name, s, best[s]))
    return out


def scenario_time_limit_s(track: Track, scenario: Scenario, speed_mph: float, max_seconds: float) -> float:
    """How long a recorded drive of ``scenario`` lasts: its route at the set speed and a few seconds of standing before a
    blocked road (following a slower car, the route at its speed), at most ``max_seconds``."""
    route = scenario.route_m or track.length_m
    if scenario.moving:
        return min(route_time_limit_s(route, speed_mph * MPH_TO_MPS, [o.speed_mps for o in scenario.obstacles]), max_seconds)
    return min(route / (speed_mph * MPH_TO_MPS) + 5.0, max_seconds)


def record_scenarios(
    out_dir: str | os.PathLike[str],
    tracks: Sequence[int],
    scenarios: Sequence[str],
    seeds: Sequence[int],
    fps: float = 10.0,
    noise_std: float = 0.05,
    speed_mph: float = 9.0,
    cameras: tuple[str, ...] = ("center", "left", "right"),
    sim_config: SimConfig | None = None,
    progress: bool = True,
    max_seconds: float = 75.0,
    pilot: PilotSpec | None = None,
    max_standing_s: float = 2.0,
    backend: Backend | None = None,
    clock_start: datetime | None = None,
) -> dict:
    """Drive the avoiding expert (or ``pilot``, labelled by it) over tracks × scenarios × seeds and append every frame to
    ``out_dir``, on ``backend`` (default: in this process; the log is the same on every backend). A driving ``pilot``
    that stands still longer than ``max_standing_s`` is not recorded until it moves (stuck before an obstacle, it would
    repeat one frame until the time limit). ``clock_start``: the image names' clock (default: now). Returns a summary."""
    check_training_split(tracks, seeds)
    for name in scenarios:
        scenario_info(name)  # an unknown name lists the valid ones
    cfg = sim_config or SimConfig()
    select_cameras(cfg.cameras, list(cameras))
    if fps > 1 / cfg.dt_s + 1e-9:
        cfg = replace(cfg, dt_s=1.0 / fps)
    dagger = pilot is not None and pilot.kind != "expert-avoid"
    wall = time.perf_counter()
    episodes = []
    built: dict[int, Track] = {}
    for t in tracks:
        if t not in built:
            built[t] = Track.generate(t, cfg.track)
        track = built[t]
        for name in scenarios:
            for seed in seeds:
                obstacles = ScenarioConfig(name, seed)
                limit = scenario_time_limit_s(track, obstacles.build(track), speed_mph, max_seconds)
                settings = {"scenario": name, "scenario_seed": seed, "noise_std": noise_std, "speed_mph": speed_mph}
                settings["pilot"] = "expert-avoid"
                if dagger and pilot is not None:
                    settings.update(pilot=pilot.label, labels="expert-avoid", noise_std=0.0)
                    driver: PilotRecipe = pilot
                    parts: tuple[PartRecipe, ...] = (
                        AvoidingExpertLabelRecipe(ExpertConfig(speed_mph=speed_mph)),
                        RecordingRecipe(tuple(cameras), fps, tuple(settings.items()), max_standing_s),
                    )
                else:
                    driver = ExpertSpec(ExpertConfig(speed_mph=speed_mph, noise_std=noise_std), seed=t * 7919 + seed, avoiding=True)
                    parts = (RecordingRecipe(tuple(cameras), fps, tuple(settings.items())),)
                episodes.append(Episode(driver, t, sim_config=cfg, laps=None, max_seconds=limit, obstacles=obstacles, parts=parts))
    _, rows = record_episodes(out_dir, episodes, backend, clock_start=clock_start, relative_paths=True, progress=progress)
    return {"rows": rows, "drives": len(episodes), "out": os.fspath(out_dir), "wall_s": time.perf_counter() - wall}


PASSING_SCENARIOS = ("lane_box", "lane_cones", "stopped_car", "lane_blocked")


def _read_split_source(recording: str | os.PathLike[str]) -> tuple[Path, list[list[str]], dict, dict]:
    """A recording from :func:`record_scenarios`: its folder, driving-log rows, and ground-truth and obstacle rows by image."""
    import csv

    src = Path(recording)
    need = [src / n for n in ("driving_log.csv", "ground_truth.csv", "obstacles.csv", "drivelab.json")]
    for p in need:
        if not p.is_file():
            raise MissingFileError(
                p, f"missing: {src} is not a recording from drivelab agv record (it needs {', '.join(q.name for q in need)})"
            )
    with open(need[0], newline="") as f:
        log = [r for r in csv.reader(f) if r and not r[0].startswith("center")]
    with open(need[1], newline="") as f:
        gt = {r["center"]: r for r in csv.DictReader(f)}
    with open(need[2], newline="") as f:
        ob = {r["center"]: r for r in csv.DictReader(f)}
    for row in log:
        if row[0] not in gt or row[0] not in ob:
            raise FileFormatError(need[1] if row[0] not in gt else need[2], f"no row for {row[0]} of {need[0]}")
    return src, log, gt, ob


def _write_split(src: Path, out: Path, rows: list[list[str]]) -> Path:
    """``rows`` of ``src``'s log as a log of their own in ``out`` (absolute image paths, ``src``'s ``drivelab.json``)."""
    import csv
    import io
    import shutil

    from drivelab._io import atomic_write_text

    base = src.resolve()
    absolute = [[str(base / p) if p and not Path(p).is_absolute() else p for p in row[:3]] + row[3:] for row in rows]
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(absolute)
    atomic_write_text(out / "driving_log.csv", buf.getvalue())
    shutil.copyfile(src / "drivelab.json", out / "drivelab.json")
    return out


def split_passing(
    recording: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    lane_every: int = 4,
    offset_m: float = 0.25,
    near_m: float = 15.0,
    exclude_scenarios: Collection[str] = (),
) -> tuple[Path, Path, int, int]:
    """Split a recording from :func:`record_scenarios` into its passing rows and a thinned rest, as two logs.

    Passing rows: the car more than ``offset_m`` off its lane center, or an in-path obstacle within
    ``near_m`` in a scenario where the car should pass. The rest keeps every ``lane_every``-th
    row. Both logs point at the recording's images (absolute paths) and copy its
    ``drivelab.json``; training on ``[rest, passing, passing, passing]`` oversamples passing ×3.
    Rows of ``exclude_scenarios`` go to neither.
    Returns (passing folder, rest folder, passing rows, rest rows).
    """
    if lane_every < 1:
        raise ValueError(f"lane_every must be >= 1, got {lane_every}")
    src, log, gt, ob = _read_split_source(recording)
    passing, rest = [], []
    for i, row in enumerate(log):
        g, o = gt[row[0]], ob[row[0]]
        if o["scenario"] in exclude_scenarios:
            continue
        off = abs(float(g["lateral_offset_m"])) > offset_m
        near = o["scenario"] in PASSING_SCENARIOS and o["in_path"] == "1" and float(o["distance_m"]) < near_m
        if off or near:
            passing.append(row)
        elif i % lane_every == 0:
            rest.append(row)
    out = Path(out_dir)
    return _write_split(src, out / "passing", passing), _write_split(src, out / "rest", rest), len(passing), len(rest)


def split_returning(
    recording: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    offset_m: float = 0.25,
    clear_ahead_m: float = 25.0,
    window_m: float = 40.0,
    exclude_scenarios: Collection[str] = (),
) -> tuple[Path, int]:
    """The rows of a recording from :func:`record_scenarios` where the car comes back to its lane after a pass, as a log.

    A row returns when the car is more than ``offset_m`` off its lane center, its rear has passed an obstacle of its lane
    less than ``window_m`` ago, and nothing of its lane is beside it or within ``clear_ahead_m`` ahead (nearer, the expert
    may stay in the other lane for the next group). The obstacles are placed again from the rows' track, scenario and
    seed (on the default track generator, as ``drivelab agv record`` drives) and the car's pose. The lane network's other
    rows all have the car in its lane; trained on these too it learns the way back from the other lane, where it had
    only its lane's view to go by (from the other lane's center it steered outward until the safety driver took over
    in 14 of 140 held-out runs, measured). Rows of ``exclude_scenarios`` are left out.
    Returns (folder ``out_dir/returning``, rows).
    """
    from drivelab.sim.avoidance import footprint_half, obstacles_ahead
    from drivelab.sim.scenario import build_scenario
    from drivelab.sim.simulator import GroundTruth
    from drivelab.sim.track import Track
    from drivelab.sim.vehicle import VehicleConfig

    src, log, gt, ob = _read_split_source(recording)
    car = VehicleConfig()
    tracks: dict[int, Track] = {}
    scenarios: dict[tuple[int, str, int], Scenario] = {}
    returning, hint = [], None
    for row in log:
        g, o = gt[row[0]], ob[row[0]]
        if o["scenario"] in exclude_scenarios or o["scenario"] not in PASSING_SCENARIOS:
            hint = None
            continue
        try:
            num = {k: float(g[k]) for k in ("time_s", "x_m", "y_m", "yaw_rad", "speed_mps", "heading_error_rad", "lateral_offset_m",
                                            "lane_curvature_inv_m")}  # fmt: skip
            seed, key = int(g["track"]), (int(g["track"]), o["scenario"], int(o["scenario_seed"]))
        except (KeyError, TypeError, ValueError) as e:
            raise FileFormatError(src / "ground_truth.csv", f"row {row[0]}: a track, scenario seed or pose field is missing or "
                                  f"not a number ({e}; obstacles.csv gives the scenario seed)") from None  # fmt: skip
        if abs(num["lateral_offset_m"]) <= offset_m:
            hint = None  # the projection's hint walks only so far: rows far apart start from none
            continue
        if seed not in tracks:
            tracks[seed] = Track.generate(seed)
        track = tracks[seed]
        if key not in scenarios:
            scenarios[key], hint = build_scenario(track, key[1], key[2]), None
        sc = scenarios[key]
        hint, s_m, _, _, _ = track.project_point(num["x_m"], num["y_m"], hint)
        pose = GroundTruth(**num, s_m=s_m, progress_m=0.0, lap=0, off_road=False, collision=False, steering=0.0, throttle=0.0,
                           brake=0.0)  # fmt: skip
        lane = [
            (a, 2 * footprint_half(sc.obstacles[a.index])[0] + car.length_m) for a in obstacles_ahead(track, sc, pose, car) if a.in_lane
        ]
        behind = any(-span - window_m <= a.distance_m < -span for a, span in lane)  # its rear beyond it: passed
        if behind and not any(-span <= a.distance_m <= clear_ahead_m for a, span in lane):
            returning.append(row)
    return _write_split(src, Path(out_dir) / "returning", returning), len(returning)
