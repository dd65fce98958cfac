import math

import numpy as np
import pytest

from drivelab.sim.track import HELDOUT_SEED_START, TRAIN_SEED_LIMIT, Track, TrackConfig, _min_far_distance, is_heldout_seed


def test_circle_arc_length_matches_analytic():
    tr = Track.circle(50.0)
    assert tr.length_m == pytest.approx(2 * math.pi * 50.0, rel=1e-5)
    assert np.allclose(tr.curvature_inv_m, 1 / 50.0, rtol=1e-6)  # counter-clockwise: left turn, positive


@pytest.mark.parametrize("seed", list(range(0, 40, 3)) + [10000, 10007, 12345, 99999])
def test_generated_tracks_meet_the_spec(seed):
    tr = Track.generate(seed)
    assert 400 <= tr.length_m <= 1500
    assert 1 / np.abs(tr.curvature_inv_m).max() >= 15.0
    # closed: the last point is one spacing from the first
    assert np.hypot(*(tr.xy[0] - tr.xy[-1])) == pytest.approx(tr.spacing_m, rel=0.05)
    # no self-intersection: far-apart parts of the loop keep the road (and a margin) apart
    assert _min_far_distance(tr.xy[:, 0], tr.xy[:, 1]) > 2 * (tr.road_half_width_m + tr.config.shoulder_width_m)


def test_same_seed_same_track_different_seed_different_track():
    a, b, c = Track.generate(7), Track.generate(7), Track.generate(8)
    assert np.array_equal(a.xy, b.xy)
    assert a.xy.shape != c.xy.shape or not np.allclose(a.xy, c.xy)


def test_seed_split_constants():
    assert TRAIN_SEED_LIMIT == HELDOUT_SEED_START == 10000
    assert not is_heldout_seed(9999) and is_heldout_seed(10000)


def test_signed_offset_and_heading_error():
    tr = Track.generate(5)
    for s in (10.0, 200.0, 333.3):
        x, y, yaw = tr.lane_pose(s, lateral_offset_m=0.4)
        p = tr.project(np.array([[x, y]]))
        assert p.lateral_offset_m[0] == pytest.approx(0.4, abs=1e-3)  # left of the lane center: d > 0
        assert tr.heading_error(yaw + 0.1, p)[0] == pytest.approx(0.1, abs=1e-3)  # pointing left: φ > 0
        x, y, _ = tr.lane_pose(s, lateral_offset_m=-0.7)
        assert tr.project(np.array([[x, y]])).lateral_offset_m[0] == pytest.approx(-0.7, abs=1e-3)
        # the single-point fast path agrees with the vectorised projection
        i, s_fast, off, heading, _ = tr.project_point(x, y, hint=int(s / tr.spacing_m) + 3)
        assert off - tr.lane_offset_m == pytest.approx(-0.7, abs=1e-3)
        assert s_fast == pytest.approx(s, abs=0.05)


@pytest.mark.parametrize("jump_samples", [-900, 900])
def test_the_fast_projection_finds_a_point_far_from_its_hint_either_way(jump_samples: int):
    tr = Track.generate(5)
    s = 300.0
    x, y, _ = tr.lane_pose(s)
    hint = int(s / tr.spacing_m) - jump_samples  # a teleport: 900 samples (225 m) behind or ahead of the hint
    _, s_fast, off, _, _ = tr.project_point(x, y, hint=hint)
    assert s_fast == pytest.approx(s, abs=0.05)  # a walk stops after 400 samples: the global search must take over
    assert off == pytest.approx(tr.lane_offset_m, abs=1e-3)


def test_right_hand_lane_and_waypoints_in_car_frame():
    tr = Track.generate(2)
    assert tr.lane_offset_m == pytest.approx(-3.7 / 2)  # right lane of a two-way road
    x, y, yaw = tr.lane_pose(50.0)
    wp = tr.waypoints(x, y, yaw, 50.0, count=5, spacing_m=2.0)
    assert wp.shape == (5, 2)
    assert np.all(np.diff(wp[:, 0]) > 0)  # ahead of the car, in order
    assert np.all(np.abs(wp[:, 1]) < 1.0)  # near the car's lane
    assert TrackConfig(layout="single", lane_width_m=7.4).lane_offset_m == 0.0


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"lane_width_m": -1.0}, "lane_width_m"),
        ({"lanes_per_direction": 0}, "lanes_per_direction"),
        ({"layout": "three_way"}, "layout"),
        ({"min_radius_m": 0.0}, "min_radius_m"),
    ],
)
def test_invalid_track_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        TrackConfig(**kwargs)
