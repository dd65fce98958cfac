"""Fixtures of the bridge tests: a real (tiny) trained PilotNet folder, real camera frames, a server on a free loopback port."""

from __future__ import annotations

import logging

import pytest


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory: pytest.TempPathFactory):
    """PilotNet trained for one epoch on 6 s of expert driving, through the project's own commands (~10 s)."""
    from drivelab.cli import main

    root = tmp_path_factory.mktemp("bridge_model")
    assert (
        main(["record", str(root / "data"), "--track", "0", "--seconds", "6", "--noise", "0.1", "--cameras", "center", "--no-scenery"]) == 0
    )
    assert main(["train", str(root / "data"), "--out", str(root / "model"), "--epochs", "1", "--workers", "0"]) == 0
    return root / "model"


@pytest.fixture(scope="session")
def model_pilot(model_dir):
    from drivelab.driving import PilotOptions, pilot_spec

    return pilot_spec(str(model_dir), PilotOptions()).build()


@pytest.fixture(scope="session")
def jpegs() -> list[bytes]:
    """Center-camera frames of the embedded simulator along track 3, JPEG-encoded as the Unity simulator sends them."""
    from drivelab.bridge.protocol import encode_image
    from drivelab.sim.simulator import Simulator

    sim = Simulator(3)
    out = []
    for s in range(0, 200, 20):
        sim.reset(s_m=float(s))
        out.append(encode_image(sim.render_camera("center")))
    return out


@pytest.fixture()
def server(model_pilot):
    """``drivelab serve``'s server with the trained model, on a port the OS picks; stopped after the test."""
    from drivelab.bridge.server import BridgeServer

    srv = BridgeServer(model_pilot, port=0).start()
    yield srv
    srv.stop()


@pytest.fixture()
def bridge_log(caplog: pytest.LogCaptureFixture) -> pytest.LogCaptureFixture:
    caplog.set_level(logging.INFO, logger="drivelab.bridge")
    return caplog
