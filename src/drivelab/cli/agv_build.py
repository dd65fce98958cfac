"""``drivelab agv build-pilot``: the camera-only avoiding pilot of docs/agv.md from nothing, in one resumable command.

The recipe is the nine commands of docs/agv.md ("Commands"), run in order, each in its own process:
the avoiding expert's recording, the lane perception, the first pilot, two DAgger rounds (the pilot
drives, the expert labels), the pass perception trained on the pilot's own drives (it reads the car's
own lane too, which the pilot's lane wait needs; the lane perception does not), and its installation
as the pilot's ``pass_perception/``. Recordings are split over ``--jobs`` processes by
track, each part into its own folder. ``OUT/build.json`` (written atomically after each step) holds
the settings and the steps done; the same command again goes on from the first step not done,
whose partial output is removed first, so an interrupted build loses at most the step it was in.
"""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

BUILD_FORMAT, BUILD_FORMAT_VERSION, BUILD_CARD = "drivelab-agv-build", 1, "build.json"
#: the scenarios the DAgger rounds drive: the four where the pilot passes
DAGGER_SCENARIOS = "lane_box,lane_cones,stopped_car,lane_blocked"
PILOT_NAME = "pilot_d2"  #: the finished pilot's folder, under OUT
#: settings whose old values (until 2026-12-22) do not keep a build from going on: a step already done keeps what it
#: trained, one still to do trains every epoch. setting -> (its step, the old value)
LIMITS_DROPPED = {"perception_max_seconds": ("perc", 1500.0), "pass_perception_max_seconds": ("perc3", 1800.0)}
#: settings added since builds began: a card without one was built as its value here says
SETTINGS_ADDED = {"perception_bend_tracks": 0}


@dataclass(frozen=True)
class BuildConfig:
    """The recipe's sizes; the defaults are the ones measured in docs/agv_notebook.md (P4)."""

    tracks: str = "0-15"  #: recording and DAgger tracks
    perception_tracks: str = "0-9"
    perception_seeds: str = "0-2"  #: driven by the avoiding expert ...
    perception_plain_seeds: str = "3-4"  #: ... and by the plain expert, straight at the obstacles
    val_tracks: str = "10-12"  #: the perceptions' threshold is chosen on these (training tracks, not trained on)
    perception_epochs: int = 6
    #: the lane perception's ``--bend-tracks``: obstacles after tight bends too. 10 met the camera warning's target and
    #: gave the pilot with 0 collisions on both held-out seeds (docs/agv_notebook.md, 2026-12-22); 0 until then
    perception_bend_tracks: int = 10
    #: the perceptions' training time limits (s; None: none, every epoch is trained). 1 500 and 1 800 until 2026-12-22:
    #: limits made the recipe depend on the machine's speed (on a slow day the lane perception stopped at its limit
    #: mid-schedule, under-trained)
    perception_max_seconds: float | None = None
    pass_perception_max_seconds: float | None = None
    pilot_epochs: tuple[int, int, int] = (4, 4, 3)  #: the first pilot, after one and after two DAgger rounds
    lane_epochs: int = 3  #: each pilot's lane network
    drive_seconds: float | None = None  #: cap every recorded and collected drive (simulated s; None: the commands' own)
    no_scenery: bool = True

    def __post_init__(self) -> None:
        from drivelab.cli.common import track_range

        for f in ("tracks", "perception_tracks", "perception_seeds", "perception_plain_seeds", "val_tracks"):
            try:
                track_range(getattr(self, f))
            except Exception as e:  # argparse's error says what was expected
                raise ValueError(f"BuildConfig.{f}: {e}") from None
        if self.perception_bend_tracks < 0:
            raise ValueError(f"BuildConfig.perception_bend_tracks must be >= 0, got {self.perception_bend_tracks}")
        if min(self.perception_epochs, self.lane_epochs, *self.pilot_epochs) < 1 or len(self.pilot_epochs) != 3:
            raise ValueError(
                f"BuildConfig: epochs must be >= 1 (perception {self.perception_epochs}, pilots {self.pilot_epochs}, "
                f"lane {self.lane_epochs})"
            )
        for f in ("drive_seconds", "perception_max_seconds", "pass_perception_max_seconds"):
            value = getattr(self, f)
            if value is not None and not value > 0:  # nan too
                raise ValueError(f"BuildConfig.{f} must be > 0 or None, got {value}")


@dataclass(frozen=True)
class Step:
    name: str  #: also its folder under OUT
    what: str
    parts: tuple[tuple[str, ...], ...]  #: one drivelab argv per process, run side by side
    outputs: tuple[str, ...]  #: folders under OUT it writes (removed when the step is redone)


def _split(tracks: str, jobs: int) -> list[str]:
    """Contiguous chunks of the track list, one per process (tracks 0-15 over 2: '0-7', '8-15')."""
    from drivelab.cli.common import track_range

    ts = track_range(tracks)
    n = max(1, min(jobs, len(ts)))
    return [_ranges(ts[k * len(ts) // n : (k + 1) * len(ts) // n]) for k in range(n)]


def _ranges(ts: list[int]) -> str:
    """[0, 1, 2, 5] -> '0-2,5' (what --tracks reads)."""
    runs: list[list[int]] = []
    for t in ts:
        if runs and t == runs[-1][1] + 1:
            runs[-1][1] = t
        else:
            runs.append([t, t])
    return ",".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def steps(cfg: BuildConfig, jobs: int = 2) -> list[Step]:
    """The recipe, as drivelab command lines relative to OUT."""
    scenery = ("--no-scenery",) if cfg.no_scenery else ()
    drive_cap = () if cfg.drive_seconds is None else ("--drive-seconds", str(cfg.drive_seconds))
    chunks = _split(cfg.tracks, jobs)

    def record(name: str, scenarios: str, seed: int, pilot: str | None, what: str) -> Step:
        outs = tuple(f"{name}/{i}" for i in range(len(chunks)))
        who = () if pilot is None else ("--pilot", pilot)
        parts = tuple(
            ("agv", "record", "--out", o, "--tracks", t, "--scenarios", scenarios, "--seeds", str(seed), *who, *scenery, *drive_cap)
            for o, t in zip(outs, chunks, strict=True)
        )
        return Step(name, what, parts, (name,))

    def perception(name: str, max_s: float | None, recordings: tuple[str, ...], what: str) -> Step:
        argv = ("agv", "train-perception", "--out", name, "--tracks", cfg.perception_tracks, "--seeds", cfg.perception_seeds,
                "--plain-seeds", cfg.perception_plain_seeds, "--epochs", str(cfg.perception_epochs), "--max-seconds", str(max_s or 0),
                "--val-tracks", cfg.val_tracks, *scenery, *drive_cap)  # fmt: skip
        if recordings:  # the pass perception: it reads the car's own lane too (the pilot's lane wait)
            argv += ("--recordings", *recordings, "--recording-every", "1", "--recording-min-offset", "1")
        else:  # the lane perception: the path only, as measured
            argv += ("--no-lane",)
            if cfg.perception_bend_tracks:
                argv += ("--bend-tracks", str(cfg.perception_bend_tracks))
        return Step(name, what, (argv,), (name,))

    def pilot(name: str, data: tuple[str, ...], epochs: int, what: str) -> Step:
        argv = ("agv", "train-pilot", *data, "--perception", "perc", "--out", name, "--epochs", str(epochs),
                "--lane-epochs", str(cfg.lane_epochs), "--lane-returns")  # fmt: skip
        return Step(name, what, (argv,), (name,))

    rec = tuple(f"rec/{i}" for i in range(len(chunks)))
    dag1 = tuple(f"dag1/{i}" for i in range(len(chunks)))
    dag2 = tuple(f"dag2/{i}" for i in range(len(chunks)))
    e0, e1, e2 = cfg.pilot_epochs
    return [
        record("rec", "all", 0, None, "the avoiding expert over every scenario"),
        perception("perc", cfg.perception_max_seconds, (), "the lane perception (the expert's drives)"),
        pilot("pilot", rec, e0, "the first camera pilot"),
        record("dag1", DAGGER_SCENARIOS, 1, "pilot", "DAgger round 1: the pilot drives, the expert labels"),
        pilot("pilot_d1", rec + dag1, e1, "the pilot after one round"),
        record("dag2", DAGGER_SCENARIOS, 2, "pilot_d1", "DAgger round 2"),
        pilot(PILOT_NAME, rec + dag1 + dag2, e2, "the pilot after two rounds"),
        perception("perc3", cfg.pass_perception_max_seconds, dag1 + dag2, "the pass perception (the pilot's own drives, off its lane)"),
        Step("passing", "perc3 installed as the pass perception", (("agv", "set-perception", PILOT_NAME, "perc3", "--passing"),), ()),
    ]


def _read_card(out: Path, settings: dict) -> dict:
    from drivelab.errors import FileFormatError

    path = out / BUILD_CARD
    if not path.exists():
        return {"format": BUILD_FORMAT, "format_version": BUILD_FORMAT_VERSION, "config": settings, "steps": {}}
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise FileFormatError(path, f"not JSON ({e})") from None
    if not isinstance(card, dict) or card.get("format") != BUILD_FORMAT or not isinstance(card.get("steps"), dict):
        raise FileFormatError(path, f"expected a {BUILD_FORMAT!r} card with 'config' and 'steps'")
    was = card.setdefault("config", {})
    for key, value in SETTINGS_ADDED.items():
        was.setdefault(key, value)
    for key, (step, old) in LIMITS_DROPPED.items():  # a build begun with the old time limits goes on without them
        if was.get(key) == old and settings.get(key) is None:
            if step not in card["steps"]:  # the step is still to run, and runs without the limit
                was[key] = settings[key]
            settings = {k: v for k, v in settings.items() if k != key}
    changed = [f"{k}: {was.get(k)!r} then, {v!r} now" for k, v in settings.items() if was.get(k) != v]
    if changed:
        raise FileFormatError(path, f"this build was started with other settings ({'; '.join(changed)}); give those or another --out")
    return card


def _settings(cfg: BuildConfig, jobs: int) -> dict:
    """What the steps depend on, as the card stores it (tuples as lists); ``jobs`` too: it names the recordings' parts."""
    return json.loads(json.dumps({**asdict(cfg), "jobs": jobs}))


def _command(argv: tuple[str, ...]) -> str:
    return "drivelab " + shlex.join(argv)


def build(out: Path, cfg: BuildConfig, jobs: int = 2, dry_run: bool = False) -> Path:
    """Run the recipe's steps not yet done in ``out``; returns the pilot folder."""
    from drivelab._io import atomic_write_text

    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out} is a file; --out must be a folder")
    card = _read_card(out, _settings(cfg, jobs))
    plan = steps(cfg, jobs)
    for i, step in enumerate(plan, 1):
        done = card["steps"].get(step.name)
        head = f"[{i}/{len(plan)}] {step.name}: {step.what}"
        if done is not None:
            print(f"{head} — done ({done['seconds']:.0f} s)")
            continue
        print(f"{head}\n" + "\n".join(f"    {_command(p)}" for p in step.parts), flush=True)
        if dry_run:
            continue
        out.mkdir(parents=True, exist_ok=True)
        for o in step.outputs:  # what an interrupted try left
            shutil.rmtree(out / o, ignore_errors=True)
        t0 = time.perf_counter()
        _run_parts(out, step)
        card["steps"][step.name] = {"seconds": round(time.perf_counter() - t0, 1), "commands": [_command(p) for p in step.parts]}
        atomic_write_text(out / BUILD_CARD, json.dumps(card, indent=2))
    pilot = out / PILOT_NAME
    if not dry_run:
        total = sum(s["seconds"] for s in card["steps"].values())
        print(f"built {pilot} ({total / 60:.0f} min of steps); grade it with: drivelab evaluate {pilot} --scenario all --no-scenery")
    return pilot


def _run_parts(out: Path, step: Step) -> None:
    """The step's processes side by side; the first part's output reaches the terminal, the others' go to OUT/logs."""
    logs = out / "logs"
    procs: list[subprocess.Popen] = []
    files = []
    try:
        for k, argv in enumerate(step.parts):
            cmd = [sys.executable, "-m", "drivelab", *argv]
            if k == 0:
                procs.append(subprocess.Popen(cmd, cwd=out))
            else:
                logs.mkdir(exist_ok=True)
                f = open(logs / f"{step.name}.{k}.log", "w", encoding="utf-8")  # noqa: SIM115 - closed below
                files.append(f)
                print(f"    (part {k + 1} of {len(step.parts)}: its output in {f.name})", flush=True)
                procs.append(subprocess.Popen(cmd, cwd=out, stdout=f, stderr=subprocess.STDOUT))
        codes = [p.wait() for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.wait()
        for f in files:
            f.close()
    from drivelab.errors import DrivelabError

    bad = [(k, c) for k, c in enumerate(codes) if c != 0]
    if bad:
        k, c = bad[0]
        raise DrivelabError(
            f"step {step.name!r} failed: {_command(step.parts[k])} exited with {c} (in {out}); the steps before it are kept in "
            f"{out / BUILD_CARD}: the same command again redoes this one"
        )
