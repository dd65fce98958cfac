"""Driving with a trained model: the center camera through PilotNet, speed by a PI controller.

Inference runs in onnxruntime (model.onnx) and falls back to torch (model.safetensors). The
speed controller is drive.py's: ``throttle = Kp·(set − v) + Ki·Σ(set − v)`` with Kp 0.1 and
Ki 0.002 per frame, set speed 9 mph by default; a negative command brakes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivelab.data.augment import SteeringGeometry
from drivelab.data.preprocess import PreprocessConfig, preprocess
from drivelab.sim.expert import Controls
from drivelab.sim.simulator import GroundTruth, Simulator
from drivelab.sim.vehicle import MPH_TO_MPS


class IncompatibleModelError(ValueError):
    pass


@dataclass
class SpeedController:
    set_mph: float = 9.0
    kp: float = 0.1
    ki: float = 0.002
    integral: float = 0.0

    def __call__(self, speed_mph: float) -> tuple[float, float]:
        """(throttle, brake) for the measured speed."""
        err = self.set_mph - speed_mph
        self.integral += err
        u = self.kp * err + self.ki * self.integral
        return (min(u, 1.0), 0.0) if u >= 0 else (0.0, min(-u, 1.0))


class SteeringModel:
    """Preprocessed frames (N, 66, 200, 3) uint8 -> model outputs (N, outputs)."""

    def __init__(self, model_dir: str | os.PathLike[str], backend: str = "auto", threads: int = 1) -> None:
        from drivelab.cloning.train import load_model

        self.dir = Path(model_dir)
        self.torch_model, self.meta = load_model(self.dir)  # validates the folder, reads weights without pickle
        self.backend = "torch"
        onnx_path = self.dir / "model.onnx"
        if backend in ("auto", "onnx") and onnx_path.exists():
            import onnxruntime as ort

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
            self.session = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
            self.backend = "onnx"
        elif backend == "onnx":
            raise FileNotFoundError(f"{onnx_path} is missing (backend 'onnx' asked for)")
        else:
            import torch

            torch.set_num_threads(threads)

    def __call__(self, batch_hwc: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(batch_hwc.transpose(0, 3, 1, 2))
        if self.backend == "onnx":
            return self.session.run(None, {"image": x})[0]
        import torch

        with torch.no_grad():
            return self.torch_model(torch.from_numpy(x)).numpy()


class ModelPilot:
    """A pilot for the drive loop. ``expected_preprocess``: the preprocessing this driver applies;
    a model trained with other preprocessing (or for another camera) is refused."""

    def __init__(self, model: SteeringModel, speed_mph: float = 9.0, expected_preprocess: PreprocessConfig | None = None,
                 use_model_throttle: bool = False) -> None:
        self.model, self.meta = model, model.meta
        self.name = f"model {model.dir.name}"
        self.preprocess = PreprocessConfig.from_dict(self.meta["preprocess"])
        if expected_preprocess is not None and expected_preprocess != self.preprocess:
            raise IncompatibleModelError(f"{model.dir}: the model was trained with preprocessing {self.preprocess} but this driver "
                                         f"uses {expected_preprocess}; retrain or drive with the model's preprocessing")
        self.speed_mph = speed_mph
        self.use_model_throttle = use_model_throttle and self.meta["architecture"]["outputs"] == 2
        self.geometry = SteeringGeometry()
        self.last_label: Controls | None = None
        self.last_prediction = 0.0

    @classmethod
    def load(cls, model_dir: str | os.PathLike[str], speed_mph: float = 9.0, backend: str = "auto", **kw) -> ModelPilot:  # noqa: ANN003
        return cls(SteeringModel(model_dir, backend), speed_mph, **kw)

    def check_camera(self, sim: Simulator) -> None:
        cam = self.meta.get("camera")
        if not cam:
            return
        mine = sim.cameras["center"].config
        for k in ("width_px", "height_px", "vfov_deg", "height_m", "pitch_deg"):
            if abs(float(cam[k]) - float(getattr(mine, k))) > 1e-6:
                raise IncompatibleModelError(f"{self.model.dir}: trained on a center camera with {k}={cam[k]}, "
                                             f"but this simulator's has {getattr(mine, k)}")

    def reset(self, sim: Simulator) -> None:
        self.check_camera(sim)
        self.speed = SpeedController(self.speed_mph)
        from drivelab.sim.expert import ExpertDriver

        self._expert = ExpertDriver(sim)  # only to show the expert's command beside the model's

    def steering_from_output(self, out: np.ndarray) -> float:
        value = float(out[0])
        steering = self.geometry.steering(value) if self.meta["label"] == "curvature" else value
        return max(-1.0, min(1.0, steering))

    def act(self, sim: Simulator, gt: GroundTruth) -> Controls:
        frame = sim.render_camera("center")
        out = self.model(preprocess(frame, self.preprocess)[None])[0]
        steering = self.steering_from_output(out)
        throttle, brake = self.speed(gt.speed_mps / MPH_TO_MPS)
        if self.use_model_throttle:
            throttle, brake = float(np.clip(out[1], 0, 1)), 0.0
        self.last_prediction = steering
        self.last_label = self._expert.label(gt)
        return Controls(throttle=throttle, steering=steering, brake=brake)
