import os

import cv2
import pytest

# tests run on 2 cores beside other work; keep OpenCV from oversubscribing them
cv2.setNumThreads(1)
os.environ.setdefault("TQDM_DISABLE", "1")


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


@pytest.fixture(scope="module")
def ray_local():
    """A local Ray instance of 2 CPUs for a test module, started as drivelab starts one (on loopback)."""
    ray = pytest.importorskip("ray")
    from drivelab._ray import init_ray

    if ray.is_initialized():
        ray.shutdown()
    init_ray(None, 2)
    yield ray
    ray.shutdown()
