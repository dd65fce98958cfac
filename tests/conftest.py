import multiprocessing
import os
import sys

import cv2
import pytest

# tests run on 2 cores beside other work; keep OpenCV from oversubscribing them
cv2.setNumThreads(1)
os.environ.setdefault("TQDM_DISABLE", "1")
# and torch: in N test processes (pytest -n N, make test's 2), each its share of the cores. Torch's default is a thread
# per core in every process, and OpenMP threads that spin while they wait: two processes training side by side on 2
# cores then ran the same tiny training 5x slower than with a thread each. Read when torch is first imported, here and
# in the processes the tests start (the commands run as subprocesses, their data loaders).
_TEST_PROCESSES = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _TEST_PROCESSES > 1:
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // _TEST_PROCESSES)))
# The episode pools' and data loaders' workers fork from one forkserver per test process (drivelab's start method):
# with drivelab's episode engine, its dataset, torch and OpenCV imported there once, each pool's workers start at once
# instead of importing them again (a pool of 2 took 8-12 s to drive two 0.5 s episodes, 2 s with them preloaded).
multiprocessing.set_forkserver_preload(["drivelab.driving.backends", "drivelab.driving.pilots", "drivelab.data.dataset"])


@pytest.fixture(scope="session")
def sim3():
    from drivelab.sim.simulator import Simulator

    return Simulator(3)


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory: pytest.TempPathFactory):
    """PilotNet trained for one epoch on 6 s of expert driving, through the project's own commands (~10 s); shared by the
    bridge and cockpit tests, trained once per run."""
    from drivelab.cli import main

    root = tmp_path_factory.mktemp("tiny_model")
    assert (
        main(["record", str(root / "data"), "--track", "0", "--seconds", "6", "--noise", "0.1", "--cameras", "center", "--no-scenery"]) == 0
    )
    assert main(["train", str(root / "data"), "--out", str(root / "model"), "--epochs", "1", "--workers", "0"]) == 0
    return root / "model"


@pytest.fixture(scope="session")
def _ray_module():
    ray = pytest.importorskip("ray")
    yield ray
    if ray.is_initialized():
        ray.shutdown()


@pytest.fixture
def ray_local(_ray_module):
    """A local Ray instance of 2 CPUs, started as drivelab starts one (on loopback). Tests that use it one after the
    other share it (a start takes 5-10 s); it is shut down after the last of them (an idle instance's processes take a
    few % of a core), and a test that shuts it down itself (the two-node cluster's) leaves the next a fresh one."""
    from drivelab._ray import init_ray

    if not _ray_module.is_initialized():
        init_ray(None, 2)
    return _ray_module


def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> None:
    if "ray_local" in item.fixturenames and (nextitem is None or "ray_local" not in nextitem.fixturenames):
        ray = sys.modules.get("ray")
        if ray is not None and ray.is_initialized():
            ray.shutdown()
