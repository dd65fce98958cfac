"""Driving with a trained model: the center camera through PilotNet, speed by a PI controller.

Inference runs in onnxruntime (model.onnx) and falls back to torch (model.safetensors). The
speed controller is drive.py's: ``throttle = Kp·(set − v) + Ki·Σ(set − v)`` with Kp 0.1 and
Ki 0.002 per frame, set speed 9 mph by default; a negative command brakes. A command-conditioned
model (one branch per route command) steers with the branch of ``observation.command``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from drivelab.cloning.card import is_model_folder
from drivelab.data.commands import command_index
from drivelab.data.preprocess import PreprocessConfig, preprocess
from drivelab.driving.pilots import PilotKind, PilotOptions
from drivelab.driving.speed import PIController, split_throttle
from drivelab.errors import IncompatibleModelError, MissingFileError
from drivelab.sim.camera import CameraConfig
from drivelab.sim.vehicle import SteeringGeometry
from drivelab.types import MPH_TO_MPS, Controls, Observation

__all__ = ["PILOT_KIND", "IncompatibleModelError", "ModelPilot", "SteeringModel", "load_model_pilot"]


class SteeringModel:
    """Preprocessed frames (N, 66, 200, 3) uint8, and for a branched model each frame's command -> outputs (N, outputs)."""

    def __init__(self, model_dir: str | os.PathLike[str], backend: str = "auto", threads: int = 1) -> None:
        from drivelab.cloning.train import load_model

        self.dir = Path(model_dir)
        self.torch_model, self.card = load_model(self.dir)  # validates the folder, reads weights without pickle
        self.backend = "torch"
        onnx_path = self.dir / "model.onnx"
        if backend in ("auto", "onnx") and onnx_path.exists():
            import onnxruntime as ort

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
            try:
                self.session = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
            except Exception as e:  # onnxruntime raises its own types for a damaged file
                from drivelab.errors import FileFormatError

                raise FileFormatError(
                    onnx_path,
                    f"not a readable ONNX model ({type(e).__name__}: {str(e).splitlines()[0][:200]}); "
                    "delete it to drive with the safetensors weights, or re-export",
                ) from None
            self.backend = "onnx"
        elif backend == "onnx":
            raise MissingFileError(onnx_path, "missing (backend 'onnx' asked for); drive with --backend torch or re-export")
        else:
            import torch

            torch.set_num_threads(threads)

    def __call__(self, batch_hwc: np.ndarray, commands: Sequence[str] | None = None) -> np.ndarray:
        """``commands``: one per frame (follow, left, right, straight), for a branched model; a one-branch model needs none."""
        every = self.all_branches(batch_hwc)  # (N, branches, outputs)
        if self.card.branches == 1:
            return every[:, 0]
        if commands is None or len(commands) != len(every):
            raise ValueError(f"{self.dir}: a command-conditioned model needs one route command per frame, got {commands!r}")
        return every[np.arange(len(every)), [command_index(c) for c in commands]]

    def all_branches(self, batch_hwc: np.ndarray) -> np.ndarray:
        """Every branch's outputs (N, branches, outputs); the ONNX model and the torch fallback give them side by side."""
        x = np.ascontiguousarray(batch_hwc.transpose(0, 3, 1, 2))
        if self.backend == "onnx":
            out = self.session.run(None, {"image": x})[0]
        else:
            import torch

            with torch.no_grad():
                out = self.torch_model.all_branches(torch.from_numpy(x)).numpy()
        return out.reshape(len(x), self.card.branches, self.card.outputs)


class ModelPilot:
    """A cloned network as a pilot: steering from the center camera, speed from drive.py's PI controller.

    ``expected_preprocess``: the preprocessing this driver applies; a model trained with other
    preprocessing is refused. A model trained on another center camera is refused at the first
    frame of another size, and by :meth:`check_camera` for a known rig.
    """

    cameras = ("center",)

    def __init__(
        self,
        model: SteeringModel,
        speed_mph: float = 9.0,
        expected_preprocess: PreprocessConfig | None = None,
        use_model_throttle: bool = False,
    ) -> None:
        self.model, self.card = model, model.card
        self.name = model.dir.name
        self.preprocess = self.card.preprocess
        if expected_preprocess is not None and expected_preprocess != self.preprocess:
            raise IncompatibleModelError(
                f"{model.dir}: the model was trained with preprocessing {self.preprocess} but this driver "
                f"uses {expected_preprocess}; retrain or drive with the model's preprocessing"
            )
        self.speed_mph = speed_mph
        self.use_model_throttle = use_model_throttle and self.card.outputs == 2
        self.geometry = SteeringGeometry()
        self.last_prediction = 0.0
        self.speed = PIController(speed_mph)

    @classmethod
    def load(cls, model_dir: str | os.PathLike[str], speed_mph: float = 9.0, backend: str = "auto", **kw) -> ModelPilot:  # noqa: ANN003
        return cls(SteeringModel(model_dir, backend), speed_mph, **kw)

    def check_rig(self, rig: Mapping[str, CameraConfig]) -> None:
        """Refuse to drive from a center camera other than the one the model was trained on (the drive loop calls this)."""
        cam = self.card.camera
        camera = rig.get("center")
        if not cam or camera is None:
            return
        for k in ("width_px", "height_px", "vfov_deg", "height_m", "pitch_deg"):
            if abs(float(cam[k]) - float(getattr(camera, k))) > 1e-6:
                raise IncompatibleModelError(
                    f"{self.model.dir}: trained on a center camera with {k}={cam[k]}, but this one has {getattr(camera, k)}"
                )

    def reset(self) -> None:
        self.speed = PIController(self.speed_mph)

    def steering_from_output(self, out: np.ndarray) -> float:
        value = float(out[0])
        steering = self.geometry.steering(value) if self.card.label == "curvature" else value
        return max(-1.0, min(1.0, steering))

    def act(self, observation: Observation) -> Controls:
        frame = observation.frame("center")
        cam = self.card.camera
        if cam and frame.shape[:2] != (int(cam["height_px"]), int(cam["width_px"])):
            raise IncompatibleModelError(
                f"{self.model.dir}: trained on {cam['width_px']}x{cam['height_px']} center frames, got {frame.shape[1]}x{frame.shape[0]}"
            )
        out = self.model(preprocess(frame, self.preprocess)[None], [observation.command])[0]
        steering = self.steering_from_output(out)
        throttle, brake = split_throttle(self.speed.throttle(observation.speed_mps / MPH_TO_MPS))
        if self.use_model_throttle:
            throttle, brake = float(np.clip(out[1], 0, 1)), 0.0
        self.last_prediction = steering
        return Controls(throttle=throttle, steering=steering, brake=brake)


def load_model_pilot(path: Path, options: PilotOptions) -> ModelPilot:
    return ModelPilot.load(path, speed_mph=options.speed_mph, backend=options.backend)


PILOT_KIND = PilotKind(
    name="pilotnet",
    description="a model folder from drivelab train (model.json + model.safetensors)",
    recognizes=is_model_folder,
    load=load_model_pilot,
)
