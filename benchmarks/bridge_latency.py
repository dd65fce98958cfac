"""Latency of ``drivelab serve``: telemetry frame received -> steer reply sent, over a real loopback socket.

Trains a tiny PilotNet with the project's own commands (``drivelab record`` 6 s + ``drivelab
train --epochs 1``; weights do not change the timing) unless ``--model DIR`` is given, starts
the bridge server on a free loopback port (in this process, on its own thread), and drives it
from a client that speaks the Unity simulator's dialect (raw websocket frames, lock-step, 320x160
center-camera JPEGs of the embedded simulator in base64). Reports, median and p99 over the
measured frames (after a warm-up):

- server: message received -> reply sent, as the server measures it (base64 + JPEG decode,
  preprocessing, inference, speed control, encoding, the send) — target median <= 5 ms;
- round trip: the client's send -> reply received (adds the websocket both ways);
- the parts without a socket: JPEG decode, and ``pilot.act`` (preprocess + inference).

    python benchmarks/bridge_latency.py [--frames 1000] [--model DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

import numpy as np


def stats_ms(seconds: list[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(seconds) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean()), "n": int(a.size)}


def train_tiny_model(folder: str) -> str:
    from drivelab.cli import main

    data, model = os.path.join(folder, "data"), os.path.join(folder, "model")
    if main(["record", data, "--track", "0", "--seconds", "6", "--noise", "0.1", "--cameras", "center", "--no-scenery"]) != 0:
        raise SystemExit("drivelab record failed")
    if main(["train", data, "--out", model, "--epochs", "1", "--workers", "0"]) != 0:
        raise SystemExit("drivelab train failed")
    return model


def frames(count: int) -> list[bytes]:
    """Distinct center-camera JPEGs along two tracks, as the Unity simulator would send them."""
    from drivelab.bridge.protocol import encode_image
    from drivelab.sim.simulator import Simulator

    out = []
    for track in (3, 10000):
        sim = Simulator(track)
        for k in range(count // 2):
            sim.reset(s_m=k * sim.track.length_m / (count // 2))
            out.append(encode_image(sim.render_camera("center")))
    return out


def run(model_dir: str, n_frames: int, warmup: int) -> dict:
    import cv2
    from websockets.sync.client import connect

    from drivelab.bridge import protocol as p
    from drivelab.bridge.server import BridgeServer
    from drivelab.driving import PilotOptions, pilot_spec
    from drivelab.types import MPH_TO_MPS, Observation

    cv2.setNumThreads(1)
    jpegs = frames(64)
    messages = [p.encode_telemetry(0.0, 0.0, 8.5, jpegs[i % len(jpegs)]) for i in range(n_frames + warmup)]
    pilot = pilot_spec(model_dir, PilotOptions()).build()
    server = BridgeServer(pilot, port=0).start()
    round_trip = []
    try:
        with connect(server.url, compression=None, proxy=None) as ws:
            assert ws.recv(timeout=10).startswith("0{")
            for i, message in enumerate(messages):
                t = time.perf_counter()
                ws.send(message)
                reply = ws.recv(timeout=10)
                if i >= warmup:
                    round_trip.append(time.perf_counter() - t)
                if not reply.startswith('42["steer"'):
                    raise SystemExit(f"unexpected reply {reply[:80]!r}")
    finally:
        server.stop()
    server_s = list(server.stats.latencies_s)[warmup:]
    # the same work without the socket
    decode_s, act_s = [], []
    for i in range(n_frames):
        t = time.perf_counter()
        rgb = p.decode_image(jpegs[i % len(jpegs)])
        t1 = time.perf_counter()
        pilot.act(Observation(frames={"center": rgb}, speed_mps=8.5 * MPH_TO_MPS, time_s=0.0))
        t2 = time.perf_counter()
        decode_s.append(t1 - t)
        act_s.append(t2 - t1)
    return {
        "server": stats_ms(server_s),
        "round_trip": stats_ms(round_trip),
        "jpeg_decode": stats_ms(decode_s),
        "pilot_act": stats_ms(act_s),
        "backend": getattr(getattr(pilot, "model", None), "backend", "?"),
        "jpeg_bytes_mean": float(np.mean([len(j) for j in jpegs])),
        "frames": n_frames,
        "warmup": warmup,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000, help="measured frames (default 1000)")
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--model", default=None, help="a trained model folder (default: train a tiny one)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    os.environ.setdefault("TQDM_DISABLE", "1")
    with tempfile.TemporaryDirectory() as tmp:
        model = args.model or train_tiny_model(tmp)
        result = run(model, args.frames, args.warmup)
    result.update({"machine": platform.machine(), "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d")})
    print(
        f"\nbridge latency over {args.frames} frames (after {args.warmup} warm-up), inference backend {result['backend']}, "
        f"JPEG {result['jpeg_bytes_mean'] / 1024:.1f} kB"
    )
    print(f"{'':36s} {'median ms':>9s} {'p99 ms':>7s}")
    for key, label in (
        ("server", "server: received -> reply sent"),
        ("round_trip", "client round trip"),
        ("jpeg_decode", "  JPEG decode (no socket)"),
        ("pilot_act", "  pilot.act: preprocess + infer"),
    ):
        print(f"{label:36s} {result[key]['median_ms']:9.2f} {result[key]['p99_ms']:7.2f}")
    target = result["server"]["median_ms"] <= 5.0
    print(f"target: server median <= 5 ms: {'met' if target else 'NOT met'}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
