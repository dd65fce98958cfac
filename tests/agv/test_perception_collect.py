"""The perception's frame collection drives its episodes on the engine: the frames of the same drives done by hand."""

import numpy as np

from drivelab.agv import perception as P
from drivelab.driving.loop import drive
from drivelab.driving.pilots import AvoidingExpertPilot, ExpertPilot
from drivelab.sim.expert import ExpertConfig
from drivelab.sim.scenario import ScenarioConfig
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig

CFG = SimConfig(world=WorldConfig(scenery=False))


def test_collected_frames_are_those_of_the_listed_drives_in_order() -> None:
    drives = [(3, "lane_box", 1), (2, "stopped_car", 0), (3, "lane_cones", 2)]
    for avoid in (True, False):
        got = P.collect_drives(drives, CFG, every=6, noise_std=0.05, avoid=avoid, max_seconds=2.0, progress=False)
        by_hand = P._Collect(6, P.Frames())
        for t, name, seed in drives:
            pilot = (AvoidingExpertPilot if avoid else ExpertPilot)(ExpertConfig(speed_mph=9.0, noise_std=0.05), seed=seed)
            sc = ScenarioConfig(name, seed)
            drive(Simulator(t, CFG), pilot, laps=None, max_seconds=2.0, parts=[by_hand], scenario=sc, progress=False)
        (x, y), (x0, y0) = P.Frames.join(got), P.Frames.join(by_hand.frames)
        assert len(x) == 3 * 10 and x.any() and np.array_equal(x, x0) and np.array_equal(y, y0, equal_nan=True)
