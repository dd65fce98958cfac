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


# --- closed tracks do not move: values computed with the code before open tracks existed ---------


def test_closed_track_queries_are_unchanged_by_open_tracks():
    tr = Track.generate(3)
    assert tr.closed and tr.n == 3086
    assert tr.length_m == pytest.approx(771.4857398076757, rel=1e-12)
    s = np.array([-10.0, 0.0, 123.4, tr.length_m + 5.5, 2 * tr.length_m + 77.7])  # wraps both ways
    p = tr.point_at(s, 1.3)
    old_points = [
        [108.78560673573773, -9.359517277798886],
        [104.10614668113325, -0.6561089537449221],
        [56.01390546418358, 96.68372539935125],
        [101.31416988700933, 4.082571573044554],
        [92.86252145833126, 74.16358870106941],
    ]
    assert np.allclose(p, old_points, rtol=0, atol=1e-9)
    old_heading = [2.011332237745197, 2.099829818689132, 2.8292669926541683, 2.099811436442077, 2.0240583184087386]
    assert np.allclose(tr.heading_at(s), old_heading, rtol=0, atol=1e-12)
    old_kappa = [0.013406428561111227, 0.003526231508500113, -0.007867730256173046, -0.003932306634515225, 0.02893561681199903]
    assert np.allclose(tr.lane_curvature_inv_m(s), old_kappa, rtol=0, atol=1e-12)
    pr = tr.project(p)
    assert pr.index.tolist() == [3045, 0, 493, 22, 310]
    assert np.allclose(
        pr.s_m, [761.4834966125818, 0.0005607147909831623, 123.4002828683442, 5.499898339523288, 77.69696252421495], rtol=0, atol=1e-9
    )
    old_offsets = [1.2999980646443883, 1.2999998790746454, 1.2999999692252218, 1.2999998349838868, 1.2999964514535522]
    assert np.allclose(pr.road_offset_m, old_offsets, rtol=0, atol=1e-9)
    i, s_fast, off, heading, kappa = tr.project_point(float(p[3, 0]), float(p[3, 1]), hint=22 - 7)
    assert (i, s_fast, off, heading, kappa) == pytest.approx(
        (22, 5.499898339523288, 1.2999998349838868, 2.099811853224245, -0.003903746834980856), abs=1e-9
    )


# --- open tracks ------------------------------------------------------------------------------------


def _s_curve() -> Track:
    """An open S from (0, 0) heading east: 40 m straight, a 90 degree left arc of 30 m radius, 20 m north, a 90 degree
    right arc of 20 m radius to (90, 70), heading east again."""
    a = np.linspace(0, math.pi / 2, 200)
    left = np.stack([40 + 30 * np.sin(a), 30 - 30 * np.cos(a)], axis=1)
    b = np.linspace(0, math.pi / 2, 150)
    right = np.stack([70 + 20 - 20 * np.cos(b), 50 + 20 * np.sin(b)], axis=1)
    xy = np.vstack([[[0.0, 0.0]], left, [[70.0, 50.0]], right])
    return Track.from_polyline(xy, TrackConfig(), closed=False)


def test_open_track_length_and_ends():
    tr = _s_curve()
    assert not tr.closed
    assert tr.length_m == pytest.approx((tr.n - 1) * tr.spacing_m)
    assert tr.length_m == pytest.approx(40 + 15 * math.pi + 20 + 10 * math.pi, rel=1e-3)
    assert np.allclose(tr.xy[0], [0, 0]) and np.allclose(tr.xy[-1], [90, 70])  # the ends exactly, not one rounding away
    assert tr.spacing_m == pytest.approx(0.25, rel=0.01)


@pytest.mark.parametrize("offset_m", [-3.0, -1.85, 0.0, 0.6, 3.5])
def test_open_track_projection_round_trips_inside_and_beyond_both_ends(offset_m: float):
    tr = _s_curve()
    s = np.concatenate([[-12.0, -0.3], np.linspace(0, tr.length_m, 37), [tr.length_m + 0.2, tr.length_m + 9.0]])
    p = tr.point_at(s, offset_m)
    pr = tr.project(p)
    # beyond an end: s < 0 or s > length, on the end tangent; on the arcs s is off by a few cm, as on closed
    # tracks (a chord's normal is not the sampled heading's: |offset| κ spacing / 2, plus the fitted heading's error)
    assert np.allclose(pr.s_m, s, atol=0.05)
    assert np.allclose(pr.s_m[[0, 1, -2, -1]], s[[0, 1, -2, -1]], atol=1e-6)
    assert np.allclose(pr.road_offset_m, offset_m, atol=2e-3)
    assert np.allclose(pr.lateral_offset_m, offset_m - tr.lane_offset_m, atol=2e-3)
    for k, (x, y) in enumerate(p):
        for hint in (None, int(np.clip(s[k] / tr.spacing_m, 0, tr.n - 1)) + 5):
            _, s_fast, off, _, _ = tr.project_point(float(x), float(y), hint=hint)
            assert s_fast == pytest.approx(s[k], abs=0.05) and off == pytest.approx(offset_m, abs=2e-3)


def test_open_track_extends_along_its_end_tangents():
    tr = _s_curve()
    # both ends head east (+x): beyond them the line goes straight on, the offset to its left
    assert np.allclose(tr.point_at(-5.0, 1.0), [[-5.0, 1.0]], atol=1e-3)
    assert np.allclose(tr.point_at(tr.length_m + 7.0, -2.0), [[90.0 + 7.0, 70.0 - 2.0]], atol=1e-2)
    assert tr.heading_at(-5.0) == pytest.approx(tr.heading_rad[0]) and tr.heading_at(tr.length_m + 50) == pytest.approx(tr.heading_rad[-1])
    assert tr.lane_curvature_inv_m(tr.length_m + 50) == pytest.approx(
        tr.curvature_inv_m[-1] / (1 - tr.curvature_inv_m[-1] * tr.lane_offset_m)
    )  # held
    # no wrap: an arc length beyond the end is not one near the start
    assert np.hypot(*(tr.point_at(tr.length_m + 1.0)[0] - tr.point_at(1.0)[0])) > 50
    # waypoints past the end continue straight on in the lane
    x, y, yaw = tr.lane_pose(tr.length_m)
    wp = tr.waypoints(x, y, yaw, tr.length_m, count=10, spacing_m=2.0)
    assert np.allclose(wp, np.stack([2.0 * np.arange(1, 11), np.zeros(10)], axis=1), atol=1e-6)


def test_nearest_index_on_an_open_track_never_wraps():
    a = np.linspace(0, math.radians(350), 800)  # a near-loop: its ends are 6 m apart
    tr = Track.from_polyline(np.stack([40 * np.cos(a), 40 * np.sin(a)], axis=1), TrackConfig(), closed=False)
    end = tr.point_at(tr.length_m - 0.5)
    assert tr.nearest_index(end, hint=tr.n - 3)[0] == pytest.approx(tr.n - 3, abs=2)
    assert tr.nearest_index(tr.point_at(0.5), hint=tr.n - 1)[0] <= 3  # a far hint falls back to the global search
    assert tr.project(tr.point_at(np.array([0.5, tr.length_m - 0.5]))).s_m == pytest.approx([0.5, tr.length_m - 0.5], abs=1e-3)


@pytest.mark.parametrize("radius_m, points", [(20.0, 90), (30.0, 360), (50.0, 100), (200.0, 500)])
def test_from_polyline_gives_a_sampled_circle_its_radius(radius_m: float, points: int):
    a = np.linspace(0, 2 * np.pi, points, endpoint=False)
    tr = Track.from_polyline(np.stack([radius_m * np.cos(a), radius_m * np.sin(a)], axis=1), TrackConfig(), closed=True)
    assert tr.closed and tr.length_m == pytest.approx(2 * np.pi * radius_m, rel=1e-3)
    assert np.allclose(tr.curvature_inv_m * radius_m, 1.0, atol=0.01)  # within 1 % everywhere, counter-clockwise +
    tangent = np.arctan2(tr.xy[:, 1], tr.xy[:, 0]) + np.pi / 2
    assert np.abs((tr.heading_rad - tangent + np.pi) % (2 * np.pi) - np.pi).max() < 1e-3
    cw = Track.from_polyline(np.stack([radius_m * np.cos(-a), radius_m * np.sin(-a)], axis=1), TrackConfig(), closed=True)
    assert np.allclose(cw.curvature_inv_m * radius_m, -1.0, atol=0.01)  # clockwise: right turn, negative
    arc = Track.from_polyline(
        np.stack([radius_m * np.cos(a[: points // 2]), radius_m * np.sin(a[: points // 2])], axis=1), TrackConfig(), closed=False
    )
    inner = slice(int(12 / arc.spacing_m), -int(12 / arc.spacing_m))  # the first chord of an open polyline is straight: away from it
    assert np.allclose(arc.curvature_inv_m[inner] * radius_m, 1.0, atol=0.01)


def test_from_polyline_of_a_straight_line_has_no_curvature():
    tr = Track.from_polyline(np.array([[0.0, 0.0], [10.0, 5.0], [30.0, 15.0]]), TrackConfig(), closed=False)
    assert np.abs(tr.curvature_inv_m).max() < 1e-9
    assert np.allclose(tr.heading_rad, math.atan2(1, 2))
    assert tr.length_m == pytest.approx(math.hypot(30, 15))


def test_from_polyline_uses_given_heading_and_curvature():
    a = np.linspace(0, 1.0, 400)
    xy = np.stack([25 * np.sin(a), 25 - 25 * np.cos(a)], axis=1)
    tr = Track.from_polyline(xy, TrackConfig(), closed=False, heading_rad=a, curvature_inv_m=np.full(400, 1 / 25))
    assert tr.heading_rad[0] == 0.0 and tr.heading_rad[-1] == pytest.approx(1.0, abs=1e-12)  # exact at the ends
    assert np.allclose(tr.curvature_inv_m, 1 / 25)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"xy": np.zeros((1, 2))}, "xy"),
        ({"xy": np.zeros((5, 3))}, "xy"),
        ({"spacing_m": 0.0}, "spacing_m"),
        ({"heading_rad": np.zeros(3)}, "heading_rad"),
    ],
)
def test_from_polyline_names_a_bad_argument(kwargs, field):
    args = {"xy": np.array([[0.0, 0.0], [10.0, 0.0]]), "config": TrackConfig(), "closed": False} | kwargs
    with pytest.raises(ValueError, match=field):
        Track.from_polyline(**args)


def test_the_fast_projection_of_an_open_track_agrees_with_the_vectorised_one():
    tr = _s_curve()
    rng = np.random.default_rng(0)
    s = rng.uniform(-20, tr.length_m + 20, 400)
    p = tr.point_at(s, rng.uniform(-4, 4, 400)) + rng.normal(0, 0.05, (400, 2))
    pr = tr.project(p)
    for k, (x, y) in enumerate(p):
        for hint in (None, int(np.clip(s[k] / tr.spacing_m, 0, tr.n - 1)) + 7):
            i, s_fast, off, heading, kappa = tr.project_point(float(x), float(y), hint=hint)
            assert i == pr.index[k]
            assert (s_fast, off, heading, kappa) == pytest.approx(
                (pr.s_m[k], pr.road_offset_m[k], pr.heading_rad[k], pr.curvature_inv_m[k]), abs=1e-9
            )
