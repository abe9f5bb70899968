"""Viewpoints: uniform by area over the cap above the table, deterministic by seed, looking at the target."""

import math

import numpy as np
import pytest
from scipy import stats

from synthgen.errors import UserError
from synthgen.geometry import project_points
from synthgen.render.viewpoints import ViewSpec, Viewpoint, fibonacci_viewpoints, parse_range, sample_viewpoint

SPEC = ViewSpec.parse("30:90", "0.4:1.2")


def _cap_cdf(spec):
    """Area law: the fraction of the cap below elevation e is (sin e - sin e0) / (sin e1 - sin e0)."""
    z0, z1 = math.sin(spec.elevation[0]), math.sin(spec.elevation[1])
    return lambda e: (np.sin(e) - z0) / (z1 - z0)


@pytest.mark.parametrize("spec", [SPEC, ViewSpec.parse("0:60", "0.5:0.5")])
def test_elevations_follow_the_cap_area_law(spec):
    cdf = _cap_cdf(spec)
    iid = np.array([sample_viewpoint(spec, np.random.default_rng([1, i])).elevation for i in range(2000)])
    assert stats.kstest(iid, cdf).pvalue > 0.01
    spiral = np.array([v.elevation for v in fibonacci_viewpoints(500, spec, np.random.default_rng(2))])
    # A low-discrepancy set: its empirical CDF is within 1/n of the law (iid sampling: ~1/sqrt(n)).
    assert stats.kstest(spiral, cdf).statistic <= 1.0 / 500 + 1e-9
    assert (spiral >= spec.elevation[0]).all() and (spiral <= spec.elevation[1]).all()
    # Uniform in elevation would put too few views near the horizon: the law is not that.
    if spec.elevation == SPEC.elevation:
        uniform_elevation = lambda e: (e - spec.elevation[0]) / (spec.elevation[1] - spec.elevation[0])  # noqa: E731
        assert stats.kstest(iid, uniform_elevation).pvalue < 1e-6


def test_spiral_covers_the_cap_evenly():
    views = fibonacci_viewpoints(400, SPEC, np.random.default_rng(3))
    pts = np.array([[math.cos(v.elevation) * math.cos(v.azimuth), math.cos(v.elevation) * math.sin(v.azimuth),
                     math.sin(v.elevation)] for v in views])
    # Equal-area cells: 8 azimuth sectors x 4 height bands each hold ~1/32 of the points.
    z0 = math.sin(SPEC.elevation[0])
    band = np.minimum(((pts[:, 2] - z0) / (1 - z0) * 4).astype(int), 3)
    sector = (np.mod(np.arctan2(pts[:, 1], pts[:, 0]), 2 * math.pi) / (2 * math.pi) * 8).astype(int)
    counts = np.bincount(band * 8 + sector, minlength=32)
    assert counts.min() >= 8 and counts.max() <= 17  # expected 12.5; iid sampling would spread wider
    d = np.array([v.distance for v in views])
    assert d.min() >= 0.4 and d.max() <= 1.2
    assert np.histogram(d, bins=4, range=(0.4, 1.2))[0].tolist() == [100, 100, 100, 100]  # stratified


def test_viewpoints_are_deterministic_by_seed():
    a = fibonacci_viewpoints(20, SPEC, np.random.default_rng([9, 4]))
    b = fibonacci_viewpoints(20, SPEC, np.random.default_rng([9, 4]))
    c = fibonacci_viewpoints(20, SPEC, np.random.default_rng([9, 5]))
    assert a == b and a != c
    assert sample_viewpoint(SPEC, np.random.default_rng(4)) == sample_viewpoint(SPEC, np.random.default_rng(4))


def test_camera_looks_at_the_target_from_its_elevation():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    target = np.array([0.1, -0.2, 0.05])
    for view in [Viewpoint(math.radians(35), 1.0, 0.7, 0.4), Viewpoint(math.radians(90), 2.0, 0.5, -1.0)]:
        T = view.T_world_cam(target)
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) > 0
        np.testing.assert_allclose(np.linalg.norm(T[:3, 3] - target), view.distance)
        np.testing.assert_allclose(math.asin((T[2, 3] - target[2]) / view.distance), view.elevation, atol=1e-12)
        T_cam_world = np.linalg.inv(T)
        np.testing.assert_allclose(project_points(K, T_cam_world, target[None])[0], [319.5, 239.5], atol=1e-9)
    # Without roll the image x axis is horizontal and "up" in the world is up in the image.
    T = Viewpoint(math.radians(40), 0.3, 1.0, 0.0).T_world_cam(target)
    assert abs(T[2, 0]) < 1e-12
    above = project_points(K, np.linalg.inv(T), (target + [0, 0, 0.1])[None])[0]
    assert above[1] < 239.5
    # Positive roll turns the image content counter-clockwise on screen: a point right of centre goes up.
    right_world = T[:3, 3] + T[:3, :3] @ [0.1, 0.0, 1.0]
    rolled = Viewpoint(math.radians(40), 0.3, 1.0, 0.5).T_world_cam(target)
    uv = project_points(K, np.linalg.inv(rolled), right_world[None])[0]
    assert uv[0] > 319.5 and uv[1] < 239.5


def test_default_views_keep_the_tables_up_near_the_images_up():
    """A render's default camera is upright: a vertical stick at the target points up the image, turned by
    at most the default roll (elevations below 90 deg, where up has a direction in the image)."""
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    target = np.zeros(3)
    turns = []
    for view in fibonacci_viewpoints(200, ViewSpec.parse("20:80"), np.random.default_rng(3)):
        T_cam_world = np.linalg.inv(view.T_world_cam(target))
        base, tip = project_points(K, T_cam_world, np.array([target, target + [0, 0, 0.05]]))
        du, dv = tip - base
        turns.append(math.degrees(math.atan2(du, -dv)))  # 0 when the stick points straight up the image
    assert max(abs(t) for t in turns) <= 30.0 + 1e-6
    assert max(abs(t) for t in turns) > 25.0  # the whole default range is drawn


def test_bad_ranges_are_user_errors():
    assert parse_range("30:90", "--elevation", 0, 90) == (30.0, 90.0)
    assert parse_range("45", "--elevation", 0, 90) == (45.0, 45.0)
    for text in ("90:30", "-5:60", "30:95", "abc", "1:2:3"):
        with pytest.raises(UserError):
            ViewSpec.parse(elevation=text)
    for text in ("1.0:0.5", "0:1"):
        with pytest.raises(UserError):
            ViewSpec.parse(distance=text)
    with pytest.raises(UserError):
        fibonacci_viewpoints(0, SPEC, np.random.default_rng(0))
