"""An expert driver from ground truth: curvature feed-forward + lateral feedback, PI speed control.

Steering: the wheel angle that follows the lane's curvature, plus feedback that places the
poles of the linearised lateral dynamics (d'' + 2ζω d' + ω² d = 0). Speed: a PI controller
towards the set speed, slowed where the lane ahead bends so that lateral acceleration stays
moderate. With ``noise_std > 0`` the executed steering is perturbed by an Ornstein–Uhlenbeck
process so that recordings contain recoveries, while the *label* stays the expert's clean
correction for the state the car is actually in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivelab import _validate as v
from drivelab.sim.simulator import GroundTruth
from drivelab.sim.track import Track
from drivelab.sim.vehicle import Vehicle, VehicleConfig
from drivelab.types import MPH_TO_MPS, Controls


@dataclass(frozen=True)
class ExpertConfig:
    speed_mph: float = 20.0
    natural_freq_rad_s: float = 1.6  #: ω of the lateral error dynamics
    damping: float = 0.9  #: ζ
    max_lateral_accel_mps2: float = 3.5  #: slows down for bends
    preview_s: float = 1.5  #: how far ahead bends are looked for, in seconds of driving
    kp_speed: float = 0.35
    ki_speed: float = 0.08
    noise_std: float = 0.0  #: stationary std of the steering perturbation (steering units)
    noise_tau_s: float = 0.8  #: correlation time of the perturbation

    def __post_init__(self) -> None:
        o = "ExpertConfig"
        v.in_range(o, "speed_mph", self.speed_mph, 0.5, 30.0)
        v.positive(o, "natural_freq_rad_s", self.natural_freq_rad_s)
        v.positive(o, "damping", self.damping)
        v.positive(o, "max_lateral_accel_mps2", self.max_lateral_accel_mps2)
        v.non_negative(o, "preview_s", self.preview_s)
        v.non_negative(o, "noise_std", self.noise_std)
        v.positive(o, "noise_tau_s", self.noise_tau_s)


class ExpertDriver:
    """The expert for one track: knows the lane's curvature everywhere (ground truth), drives the car of ``vehicle``."""

    def __init__(
        self,
        track: Track,
        config: ExpertConfig | None = None,
        seed: int = 0,
        vehicle: VehicleConfig | None = None,
        dt_s: float = 1.0 / 30.0,
    ) -> None:
        self.track, self.config, self.dt_s = track, config or ExpertConfig(), dt_s
        self.vehicle = Vehicle(vehicle)
        self.rng = np.random.default_rng(seed)
        tr = track
        k_lane = tr.curvature_inv_m / (1.0 - tr.curvature_inv_m * tr.lane_offset_m)
        self._k_lane = k_lane.tolist()
        # the sharpest bend within the preview distance ahead of each sample (a sliding max, circular on a loop; an open
        # route's end looks at its last sample)
        n_ahead = max(int(self.config.speed_mph * MPH_TO_MPS * self.config.preview_s / tr.spacing_m), 1)
        ak = np.abs(k_lane)
        env = ak.copy()
        shift = 1
        while shift <= n_ahead:  # doubling trick: max over [i, i + 2^j) in log steps
            ahead = np.roll(env, -shift) if tr.closed else np.append(env[shift:], np.full(min(shift, len(env)), env[-1]))[: len(env)]
            env = np.maximum(env, ahead)
            shift *= 2
        self._k_ahead = env.tolist()
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0
        self._noise = 0.0

    def target_speed_mps(self, gt: GroundTruth) -> float:
        cfg = self.config
        v_set = cfg.speed_mph * MPH_TO_MPS
        k = self._k_ahead[self._index(gt.s_m)]
        return min(v_set, math.sqrt(cfg.max_lateral_accel_mps2 / max(k, 1e-6)))

    def _index(self, s_m: float) -> int:
        tr = self.track
        i = int(s_m / tr.spacing_m)
        return i % tr.n if tr.closed else min(max(i, 0), tr.n - 1)

    def _lane_curvature(self, s_m: float) -> float:
        tr = self.track
        if not tr.closed:
            f = min(max(s_m / tr.spacing_m, 0.0), tr.n - 1.0)
            i = min(int(f), tr.n - 2)
            t = f - i
            return self._k_lane[i] * (1 - t) + self._k_lane[i + 1] * t
        f = (s_m % tr.length_m) / tr.spacing_m
        i = int(f) % tr.n
        t = f - int(f)
        return self._k_lane[i] * (1 - t) + self._k_lane[(i + 1) % tr.n] * t

    def label(self, gt: GroundTruth, target_speed_mps: float | None = None) -> Controls:
        """The expert's clean command for the current state."""
        cfg, veh, dt = self.config, self.vehicle, self.dt_s
        speed = max(gt.speed_mps, 3.0)
        k_ff = self._lane_curvature(gt.s_m + gt.speed_mps * dt)
        w, z = cfg.natural_freq_rad_s, cfg.damping
        # the body points inside the bend by the slip angle β; the course (φ + β) is what moves d
        beta_ff = math.atan(0.5 * veh.config.wheelbase_m * float(k_ff))
        course_error = gt.heading_error_rad + beta_ff
        # curvature to command (left +): follow the lane, then close the error loop
        kappa = float(k_ff) - (2 * z * w * speed * course_error + w * w * gt.lateral_offset_m) / speed**2
        steering = max(-1.0, min(1.0, veh.steering_for_curvature(-kappa)))
        target = self.target_speed_mps(gt) if target_speed_mps is None else target_speed_mps
        err = target - gt.speed_mps
        throttle = cfg.kp_speed * err + cfg.ki_speed * self._integral
        brake = 0.0
        if err < -0.8:
            brake, throttle = min(-0.25 * err, 1.0), 0.0
        return Controls(throttle=max(0.0, min(1.0, throttle)), steering=steering, brake=brake)

    def act(self, gt: GroundTruth) -> tuple[Controls, Controls]:
        """(executed, label): the executed command carries the steering perturbation."""
        cfg, dt = self.config, self.dt_s
        target = self.target_speed_mps(gt)
        lab = self.label(gt, target)
        err = target - gt.speed_mps
        if 0.0 < lab.throttle < 1.0:  # anti-windup: integrate only while not saturated
            self._integral = max(-20.0, min(20.0, self._integral + err * dt))
        elif lab.throttle == 0.0 and err > 0:
            self._integral = max(-20.0, min(20.0, self._integral + err * dt))
        if cfg.noise_std > 0:
            a = dt / cfg.noise_tau_s
            self._noise += -a * self._noise + cfg.noise_std * math.sqrt(2 * a) * float(self.rng.standard_normal())
        executed = Controls(lab.throttle, max(-1.0, min(1.0, lab.steering + self._noise)), lab.brake)
        return executed, lab
