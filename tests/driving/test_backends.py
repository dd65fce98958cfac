"""The episode engine on its backends: the same seeded results in this process, in a pool and on Ray (a local
instance and a two-node cluster that loses a node), and no worker left behind by Ctrl-C, SIGTERM or kill -9."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from drivelab._bundle import pack_folder, unpack_folder
from drivelab.cli import main
from drivelab.driving import evaluate, pilot_spec
from drivelab.driving.backends import InProcess, ProcessPool, RayBackend, run_episodes
from drivelab.driving.episodes import Episode
from drivelab.driving.scenario_report import evaluate_scenarios
from drivelab.sim.simulator import SimConfig
from drivelab.sim.world import WorldConfig

NO_SCENERY = SimConfig(world=WorldConfig(scenery=False))


def figures(evals):
    return [e.to_json() for e in evals]


def scenario_figures(evals):
    return [[r.summary() for r in e.runs] for e in evals]


def test_the_same_seeded_evaluation_on_every_backend(model_dir, ray_local):  # noqa: ARG001 - Ray up for RayBackend
    """A cloned model and the expert on two held-out tracks: the same table to the last digit in this process, in two
    processes and as Ray tasks (the model folder crossing through the object store)."""
    specs = [pilot_spec(model_dir), pilot_spec("expert")]
    runs = {
        b.name: figures(evaluate(specs, [10000, 10001], max_seconds=3, sim_config=NO_SCENERY, backend=b, progress=False))
        for b in (InProcess(), ProcessPool(2), RayBackend())
    }
    reference = runs.pop("in-process")
    assert reference[0]["overall"]["elapsed_s"] > 5  # two 3 s drives each, really driven
    assert [r["track"] for r in reference[0]["per_track"]] == [10000, 10001]
    for name, got in runs.items():
        assert got == reference, name


def test_the_same_scenario_runs_on_every_backend(ray_local):
    args = (["expert-avoid", "expert"], [10000], ["lane_blocked", "road_blocked"], [10000])
    runs = [
        scenario_figures(evaluate_scenarios([pilot_spec(p) for p in args[0]], *args[1:], NO_SCENERY, backend=b, progress=False))
        for b in (InProcess(), ProcessPool(2), RayBackend())
    ]
    assert [len(e) for e in runs[0]] == [2, 2]
    assert runs[0][0][0]["collisions"] == {}  # expert-avoid passes the blocked lane; the lane keeper hits it
    assert runs[0][1][0]["collisions"]
    assert runs[1] == runs[0] and runs[2] == runs[0]


def test_results_come_back_in_the_order_given_whatever_order_they_ran_in():
    eps = [Episode(pilot_spec("expert"), t, sim_config=NO_SCENERY, max_seconds=1, laps=None) for t in (10001, 10000, 10001, 10000)]
    done = run_episodes(eps, InProcess(), progress=False)
    assert [r.drive.track for r in done] == [10001, 10000, 10001, 10000]
    assert [r.index for r in done] == [0, 1, 2, 3]
    assert done[0].drive.summary() == done[2].drive.summary()  # a reused simulator drives as a fresh one


def test_a_packed_folder_unpacks_to_the_same_files_and_refuses_escapes(tmp_path):
    import hashlib
    import io
    import tarfile

    src = tmp_path / "model"
    (src / "sub").mkdir(parents=True)
    (src / "model.json").write_text("{}")
    (src / "sub" / "w.bin").write_bytes(b"\x00\x01")
    blob = pack_folder(src)
    assert blob == pack_folder(src)  # byte for byte: one digest, one unpacked copy per machine
    out = unpack_folder(blob, hashlib.sha256(blob).hexdigest(), tmp_path / "shipped")
    assert (out / "model.json").read_text() == "{}" and (out / "sub" / "w.bin").read_bytes() == b"\x00\x01"
    evil = io.BytesIO()
    with tarfile.open(fileobj=evil, mode="w") as tar:
        info = tarfile.TarInfo("../outside.txt")
        info.size = 1
        tar.addfile(info, io.BytesIO(b"x"))
    with pytest.raises(tarfile.OutsideDestinationError):
        unpack_folder(evil.getvalue(), "evil", tmp_path / "shipped")
    assert not (tmp_path / "outside.txt").exists()


def test_evaluate_with_scenarios_takes_jobs(capsys):
    args = ["evaluate", "expert-avoid", "--tracks", "10000-10001", "--scenario", "lane_blocked", "--scenario-seeds", "10000"]
    assert main([*args, "--no-scenery", "--jobs", "2", "--max-seconds", "4"]) == 0
    out = capsys.readouterr().out
    assert "2 tracks x 1 scenario(s)" in out and "lane_blocked   expert-avoid    2" in out


def test_evaluate_drives_each_pilot_once_per_track():
    class Counting:
        name, cameras = "counting", ()

        def __init__(self):
            self.drives = 0

        def reset(self):
            self.drives += 1

        def act(self, observation):
            from drivelab.types import Controls

            return Controls(throttle=0.2, steering=0.0)

    a, b = Counting(), Counting()
    b.name = "counting too"
    evals = evaluate([a, b], [10000, 10001, 10002], max_seconds=0.2, sim_config=NO_SCENERY, progress=False)
    assert (a.drives, b.drives) == (3, 3)
    assert [[r.track for r in e.results] for e in evals] == [[10000, 10001, 10002]] * 2


def test_a_plain_episode_after_one_with_obstacles_drives_without_them():
    """A runner reuses its simulator: the next episode must not inherit the last one's obstacles."""
    from drivelab.driving.episodes import EpisodeRunner
    from drivelab.sim.scenario import ScenarioConfig

    plain = Episode(pilot_spec("expert"), 10000, sim_config=NO_SCENERY, laps=None, max_seconds=3)
    boxed = Episode(pilot_spec("expert"), 10000, sim_config=NO_SCENERY, laps=None, max_seconds=3, obstacles=ScenarioConfig("random", 1))
    reused = EpisodeRunner()
    reused.run(boxed)
    after = reused.run(plain)
    assert len(reused._sim.scenario) == 0  # the world's own: none
    assert after.drive.summary() == EpisodeRunner().run(plain).drive.summary()


def test_a_pilot_object_cannot_be_sent_to_a_worker():
    import pickle

    from drivelab.driving.episodes import BuiltPilot
    from drivelab.driving.pilots import ExpertPilot

    with pytest.raises(TypeError, match="object of this process"):
        pickle.dumps(BuiltPilot(ExpertPilot()))


def test_a_failed_parallel_drive_terminates_the_other_workers():
    """The first result fails at once while the other worker drives 400 laps: that drive is terminated, not waited for."""
    import multiprocessing as mp

    from drivelab.driving import pilot_spec

    before = {p.pid for p in mp.active_children()}  # other tests' pools (e.g. SB3's vectorised envs) may still be up
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="track seed"):
        evaluate([pilot_spec("expert")], [-1, 10000], laps=400, jobs=2, progress=False)
    assert time.perf_counter() - t0 < 60.0  # 400 laps take minutes
    assert not [p for p in mp.active_children() if p.pid not in before and p.is_alive()]


def _process_states() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, state letter) of every process, from /proc."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # it ended meanwhile
            continue
        out[int(stat.parent.name)] = (int(fields[1]), fields[0])
    return out


def _descendants(pid: int) -> set[int]:
    procs, out, todo = _process_states(), set(), [pid]
    while todo:
        pid = todo.pop()
        kids = [c for c, (parent, _) in procs.items() if parent == pid]
        out.update(kids)
        todo += kids
    return out


def _running(pids: set[int]) -> list[int]:
    procs = _process_states()
    return [p for p in pids if p in procs and procs[p][1] != "Z"]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_sigterm_stops_a_parallel_evaluation_and_its_workers():
    cmd = [sys.executable, "-m", "drivelab", "evaluate", "expert", "--tracks", "10000-10003", "--laps", "400", "--jobs", "2", "--no-expert"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 90
        while len(_descendants(proc.pid)) < 4 and time.monotonic() < deadline:  # resource tracker, forkserver, two workers
            time.sleep(0.2)
        time.sleep(1.0)  # they are driving
        workers = _descendants(proc.pid)
        assert len(workers) >= 4, "the evaluation did not start its workers"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 143
        deadline = time.monotonic() + 15
        while _running(workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _running(workers), "workers still running after SIGTERM"
    finally:  # on a failure, leave no process driving 400 laps on the machine
        for pid in _running(workers | _descendants(proc.pid)):
            os.kill(pid, signal.SIGKILL)
        proc.kill()


API_CALLER = textwrap.dedent(
    """
    from drivelab.driving import evaluate, pilot_spec
    evaluate([pilot_spec("expert")], [10000, 10001, 10002, 10003], laps=400, jobs=2, progress=False)
    """
)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_a_killed_api_caller_leaves_no_worker_driving(sig):
    """A Python program that called ``evaluate(jobs=2)`` is interrupted, terminated or killed outright: its workers stop
    (Ctrl-C and SIGTERM: terminated by the caller; kill -9: each worker notices its caller has gone)."""
    proc = subprocess.Popen([sys.executable, "-c", API_CALLER], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 90
        while len(_descendants(proc.pid)) < 3 and time.monotonic() < deadline:  # forkserver and two workers
            time.sleep(0.2)
        time.sleep(1.0)
        workers = _descendants(proc.pid)
        assert len(workers) >= 3, "the evaluation did not start its workers"
        proc.send_signal(sig)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 15
        while _running(workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _running(workers), f"workers still running after signal {sig}"
    finally:
        for pid in _running(workers | _descendants(proc.pid)):
            os.kill(pid, signal.SIGKILL)
        proc.kill()
