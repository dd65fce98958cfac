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
