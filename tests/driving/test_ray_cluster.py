"""Ray as a cluster on one machine: two nodes that lose one mid-run, an RL run shipped to the workers, and a local
instance that listens on loopback only."""

import os
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest

# cluster_utils' nodes in this module talk over loopback (Ray reads this when it is first imported)
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

from drivelab.driving import evaluate, pilot_spec  # noqa: E402
from drivelab.driving.backends import InProcess, RayBackend, run_episodes  # noqa: E402
from drivelab.driving.episodes import Episode  # noqa: E402
from drivelab.sim.simulator import SimConfig  # noqa: E402
from drivelab.sim.world import WorldConfig  # noqa: E402

ray = pytest.importorskip("ray")
NO_SCENERY = SimConfig(world=WorldConfig(scenery=False))


def test_a_two_node_cluster_evaluates_and_survives_losing_a_node():
    """Head and worker node, one CPU each; once the worker node has returned an episode it is removed: its episodes in
    flight rerun on the head, and the table comes out complete and the same as in this process."""
    from ray.cluster_utils import Cluster

    episodes = [Episode(pilot_spec("expert"), t, sim_config=NO_SCENERY, laps=None, max_seconds=5) for t in range(10000, 10006)]
    reference = [r.drive.summary() for r in run_episodes(episodes, InProcess(), progress=False)]
    if ray.is_initialized():
        ray.shutdown()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    worker = cluster.add_node(num_cpus=1)
    try:
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, log_to_driver=False, logging_level="warning")
        assert [n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]] == ["127.0.0.1"] * 2  # on loopback only
        on_worker = f"ray node {worker.node_id[:12]}:"
        results, from_worker = [], threading.Event()

        def on_result(r):
            results.append(r)
            if r.worker.startswith(on_worker):
                from_worker.set()

        runner = threading.Thread(target=RayBackend().map, args=(episodes, on_result))
        runner.start()
        assert from_worker.wait(180), "no episode ran on the worker node"
        cluster.remove_node(worker)
        runner.join(300)
        assert not runner.is_alive()
        assert sorted(r.index for r in results) == list(range(len(episodes)))
        assert [r.drive.summary() for r in sorted(results, key=lambda r: r.index)] == reference
        assert any(not r.worker.startswith(on_worker) for r in results)  # the rest drove on the head
    finally:
        ray.shutdown()
        cluster.shutdown()


def test_an_rl_run_is_shipped_to_ray_workers_and_drives_the_same(tmp_path, ray_local):  # noqa: ARG001
    """An RL pilot given as RUN/checkpoint needs its run folder (run.json): the run is packed, without the replay."""
    from drivelab.rl.options import TrainOptions
    from drivelab.rl.train import train

    run = tmp_path / "wp"
    train(TrainOptions(agent="dqn-waypoints", out=run, steps=150, n_envs=1, progress=False, eval_every=0,
                       env_overrides=(("world", WorldConfig(scenery=False)), ("track_pool", 1))))  # fmt: skip
    assert (run / "checkpoint" / "replay.npz").exists()
    spec = pilot_spec(run / "checkpoint")
    here, there = (
        evaluate([spec], [10000, 10001], max_seconds=2, sim_config=NO_SCENERY, backend=b, progress=False)
        for b in (InProcess(), RayBackend())
    )
    assert [e.to_json() for e in here] == [e.to_json() for e in there]


LOCAL_INSTANCE = textwrap.dedent(
    """
    import os, ray  # imported first, as an API caller might, with Ray's cluster mode on
    from drivelab._ray import init_ray
    init_ray(None, 1)
    print("ready", flush=True)
    import sys; sys.stdin.read()
    """
)


def _listening(pids):
    """(address, port) of every listening TCP socket of the processes ``pids``, from /proc."""
    inodes = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # LISTEN
                addr, port = f[1].split(":")
                out.append((addr, int(port, 16)))
    return out


def _descendants(pid):
    kids, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == p and int(stat.parent.name) not in kids:
                kids.add(int(stat.parent.name))
                todo.append(int(stat.parent.name))
    return kids


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads /proc")
def test_a_local_instance_listens_on_loopback_only():
    env = {k: v for k, v in os.environ.items() if k != "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"}
    proc = subprocess.Popen([sys.executable, "-c", LOCAL_INSTANCE], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        sockets = _listening(_descendants(proc.pid) | {proc.pid})
        assert sockets, "found no listening socket of the Ray instance"
        loopback = ("0100007F", "0000000000000000FFFF00000100007F", "00000000000000000000000001000000")
        assert [s for s in sockets if s[0] not in loopback] == []
    finally:
        proc.stdin.close()
        proc.wait(timeout=60)
