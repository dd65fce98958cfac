"""Fixtures of the bridge tests: the tiny PilotNet as a pilot (its folder: tests/conftest.py's ``model_dir``), camera frames, a server."""

from __future__ import annotations

import logging

import pytest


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
