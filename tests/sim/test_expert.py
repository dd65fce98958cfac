import numpy as np
import pytest

from drivelab.driving import ExpertPilot, drive
from drivelab.sim.expert import ExpertConfig, ExpertDriver
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig

# the expert reads the ground truth only: no camera renders, so its world's ground is drawn at the coarsest resolution
# (1 m/px, not 0.08: ~150 times fewer pixels, a third of the time of a lap test; the physics are the same)
FAST = SimConfig(world=WorldConfig(scenery=False, texture_m_per_px=1.0))


@pytest.mark.parametrize("track", list(range(0, 1000, 100)) + list(range(10000, 10010)))
def test_expert_completes_a_lap_in_its_lane(track):
    sim = Simulator(track, FAST)
    result = drive(sim, ExpertPilot(), laps=1, progress=False)
    assert result.laps_completed == 1
    assert result.max_abs_offset_m < 0.5
    assert result.off_road_steps == 0
    assert result.mean_speed_mph > 12


def test_noise_perturbs_execution_but_labels_correct_it():
    sim = Simulator(8, FAST)
    ex = ExpertDriver(sim.track, ExpertConfig(noise_std=0.15), seed=1)
    gt = sim.reset()
    diffs, offsets, corrections = [], [], []
    for _ in range(900):
        executed, label = ex.act(gt)
        diffs.append(executed.steering - label.steering)
        # the label's correction relative to just following the bend: right (+) when left of center
        corrections.append(label.steering - sim.vehicle.steering_for_curvature(-gt.lane_curvature_inv_m))
        offsets.append(gt.lateral_offset_m)
        gt = sim.step(executed.throttle, executed.steering, executed.brake)
    assert np.corrcoef(corrections, offsets)[0, 1] > 0.5
    assert 0.05 < np.std(diffs) < 0.3
    assert np.max(np.abs(offsets)) > 0.1  # the perturbations move the car: recordings contain recoveries
    assert np.max(np.abs(offsets)) < 1.5


def test_noise_is_seeded():
    runs = []
    for _ in range(2):
        sim = Simulator(8, FAST)
        ex = ExpertDriver(sim.track, ExpertConfig(noise_std=0.1), seed=5)
        gt = sim.reset()
        for _ in range(100):
            e, _ = ex.act(gt)
            gt = sim.step(e.throttle, e.steering, e.brake)
        runs.append((gt.x_m, gt.y_m))
    assert runs[0] == runs[1]
