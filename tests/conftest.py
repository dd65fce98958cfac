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


#: a route log's steering per command: the turns opposite, follow and straight on the lane (a flip leaves them alone)
ROUTE_STEERING = {"follow": 0.0, "left": -0.5, "right": 0.5, "straight": 0.0}


@pytest.fixture(scope="session")
def make_route_log():
    """A factory of small hand-written route logs: ``images`` textured 320×160 frames, each recorded once under every
    command of ``commands`` (with ``follow`` ``follow_repeats`` times, as turns are rare on a route), steering by
    :data:`ROUTE_STEERING`; ``ground_truth.csv`` with a ``command`` column of CARLA's codes unless ``command_column=False``.
    The label depends on the command alone, so only a command-conditioned model can fit it."""
    import numpy as np

    from drivelab.data.udacity import COMMAND_CODES, GROUND_TRUTH_COLUMNS

    def make(folder, images=6, commands=("follow", "left", "right", "straight"), follow_repeats=3, command_column=True, seed=0):
        rng = np.random.default_rng(seed)
        (folder / "IMG").mkdir(parents=True)
        log, truth = [], []
        row = 0
        for _ in range(images):
            texture = cv2.resize(rng.integers(0, 256, (10, 20, 3), dtype=np.uint8), (320, 160), interpolation=cv2.INTER_LINEAR)
            for command in commands:
                for _ in range(follow_repeats if command == "follow" else 1):
                    name = f"center_2026_01_01_00_{row // 60000:02d}_{row // 1000 % 60:02d}_{row % 1000:03d}.jpg"
                    cv2.imwrite(str(folder / "IMG" / name), texture)
                    log.append(f"IMG/{name},,,{ROUTE_STEERING[command]},0.3,0,10\n")
                    values = [0, row / 30, 0, 0, 0, 0, 0, 0, 0, 4.47, ROUTE_STEERING[command]]
                    truth.append(",".join(map(str, [name, *values, *([COMMAND_CODES[command]] if command_column else [])])) + "\n")
                    row += 1
        (folder / "driving_log.csv").write_text("".join(log))
        header = ",".join(GROUND_TRUTH_COLUMNS if command_column else [c for c in GROUND_TRUTH_COLUMNS if c != "command"]) + "\n"
        (folder / "ground_truth.csv").write_text(header + "".join(truth))
        return folder

    return make
