"""Conventions, conics, projections and rotated boxes of synthgen.geometry (numpy half)."""

import cv2
import numpy as np
import pytest
from shapely.geometry import Polygon

import synthgen.geometry as g

K = np.array([[600.0, 0.0, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])


def look_at(eye, target, roll_rad=0.0):
    """T_cam_world for an OpenCV camera at ``eye`` looking at ``target`` (world +z up)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])
    T[:3, 3] = -T[:3, :3] @ eye
    return T


def random_rbox(rng, n=None):
    shape = (n,) if n else ()
    w = rng.uniform(2, 200, shape)
    h = w * rng.uniform(0.05, 1.0, shape)
    return np.stack([rng.uniform(-50, 700, shape), rng.uniform(-50, 500, shape), w, h, rng.uniform(-90, 90, shape)], -1)


def random_pose(rng, elevation_deg=(20, 89)):
    """A camera 0.3..1 m from a point near the origin, ``elevation_deg`` above the table."""
    elevation = np.radians(rng.uniform(*elevation_deg))
    azimuth = rng.uniform(0, 2 * np.pi)
    dist = rng.uniform(0.3, 1.0)
    target = np.array([*rng.uniform(-0.05, 0.05, 2), 0.0])
    eye = target + dist * np.array(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
    )
    return look_at(eye, target, rng.uniform(-np.pi, np.pi))


def conic_distance_px(C, uv):
    """First-order geometric distance (px) of points ``uv`` from the conic ``C``."""
    x = np.c_[uv, np.ones(len(uv))]
    f = np.einsum("ni,ij,nj->n", x, C, x)
    grad = 2 * (x @ C)[:, :2]
    return np.abs(f) / np.linalg.norm(grad, axis=1)


def same_corner_set(p, q, atol):
    return all(np.min(np.linalg.norm(q - c, axis=1)) < atol for c in p)


# --- conventions -----------------------------------------------------------------------------------


def test_rbox_to_polygon_matches_cv2_boxpoints_order_and_angle_sense():
    rng = np.random.default_rng(0)
    for r in random_rbox(rng, 50):
        expected = cv2.boxPoints(((r[0], r[1]), (r[2], r[3]), r[4]))
        np.testing.assert_allclose(g.rbox_to_polygon(r), expected, atol=1e-3)
    assert g.rbox_to_polygon(random_rbox(rng, 7)).shape == (7, 4, 2)


def test_ellipse_convention_matches_cv2_ellipse_drawing():
    """cv2.ellipse(centre, (w/2, h/2), angle) fills exactly where the rbox's conic is negative."""
    rbox = np.array([150.0, 110.0, 160.0, 70.0, 33.0])
    img = np.zeros((240, 320), np.uint8)
    cv2.ellipse(img, (150, 110), (80, 35), 33.0, 0, 360, 255, -1)
    v, u = np.mgrid[0:240, 0:320]
    x = np.stack([u, v, np.ones_like(u)], -1).astype(float)
    inside = np.einsum("...i,ij,...j->...", x, g.ellipse_to_conic(rbox), x) < 0
    drawn = img > 0
    assert (inside & drawn).sum() / (inside | drawn).sum() > 0.98
    # The mirrored angle would be far off: the test sees the sense of rotation.
    mirrored = np.einsum("...i,ij,...j->...", x, g.ellipse_to_conic(rbox * [1, 1, 1, 1, -1]), x) < 0
    assert (mirrored & drawn).sum() / (mirrored | drawn).sum() < 0.8


def test_normalize_rbox_invariants():
    rng = np.random.default_rng(1)
    raw = np.stack(
        [*rng.uniform(0, 100, (2, 400)), *rng.uniform(1, 50, (2, 400)), rng.uniform(-720, 720, 400)], -1
    )
    raw[:5, 4] = [90.0, -90.0, 270.0, 180.0, -270.0]
    out = g.normalize_rbox(raw)
    assert out.shape == raw.shape
    assert np.all(out[:, 2] >= out[:, 3])
    assert np.all((out[:, 4] >= -90) & (out[:, 4] < 90))
    np.testing.assert_allclose(g.normalize_rbox(out), out, atol=1e-12)  # idempotent
    for r, n in zip(raw, out):  # the same rectangle
        assert same_corner_set(g.rbox_to_polygon(r), g.rbox_to_polygon(n), 1e-9)
    np.testing.assert_allclose(g.normalize_rbox([0, 0, 2, 4, 10]), [0, 0, 4, 2, -80])
    assert g.normalize_rbox([0, 0, 4, 2, 90])[4] == -90.0


# --- ellipses and conics ---------------------------------------------------------------------------


def test_ellipse_conic_round_trip_including_near_90_and_near_circles():
    rng = np.random.default_rng(2)
    boxes = g.normalize_rbox(random_rbox(rng, 300))
    boxes[:4, 4] = [-90.0, 89.999999, -89.999999, 0.0]
    back = g.conic_to_ellipse(g.ellipse_to_conic(boxes))
    np.testing.assert_allclose(back[:, :4], boxes[:, :4], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(g.angle_diff_deg(back[:, 4], boxes[:, 4]), 0, atol=1e-7)
    # Near-circles: the angle is meaningless, the ellipse is not; compare conics and sizes.
    circles = boxes[:50].copy()
    circles[:, 3] = circles[:, 2] * (1 - rng.uniform(0, 1e-9, 50))
    back = g.conic_to_ellipse(g.ellipse_to_conic(circles))
    np.testing.assert_allclose(back[:, :4], circles[:, :4], rtol=1e-7)
    np.testing.assert_allclose(g.ellipse_to_conic(back), g.ellipse_to_conic(circles), atol=1e-9)


def test_conic_points_lie_on_rbox_ellipse_and_sign_convention():
    rng = np.random.default_rng(3)
    for r in random_rbox(rng, 20):
        C = g.ellipse_to_conic(r)
        assert conic_distance_px(C, g.ellipse_to_polygon(r, 100)).max() < 1e-7
        assert np.array([r[0], r[1], 1.0]) @ C @ np.array([r[0], r[1], 1.0]) < 0  # inside is negative
        np.testing.assert_allclose(g.conic_to_ellipse(-7.5 * C), g.conic_to_ellipse(C), atol=1e-9)


@pytest.mark.parametrize(
    "C",
    [np.diag([1.0, -1.0, -1.0]), np.diag([1.0, 1.0, 1.0]), np.diag([1.0, 0.0, -1.0]), np.diag([1.0, 1.0, 0.0])],
    ids=["hyperbola", "imaginary", "parabola-like", "point"],
)
def test_conic_to_ellipse_rejects_non_ellipses(C):
    with pytest.raises(ValueError):
        g.conic_to_ellipse(C)


def test_ellipse_polygon_area_preserving():
    r = np.array([10.0, 20.0, 60.0, 20.0, 30.0])
    exact = np.pi * 30 * 10
    assert abs(g.polygon_area(g.ellipse_to_polygon(r, 64, area_preserving=True)) - exact) < 1e-9 * exact
    assert g.polygon_area(g.ellipse_to_polygon(r, 64)) < exact  # inscribed


# --- projection ------------------------------------------------------------------------------------


def test_project_circle_matches_dense_sampling_of_the_3d_circle():
    rng = np.random.default_rng(4)
    for _ in range(25):
        T_cam_world = random_pose(rng)
        T_world_obj = np.eye(4)
        T_world_obj[:3, 3] = [*rng.uniform(-0.03, 0.03, 2), rng.uniform(0, 0.1)]
        T_cam_obj = T_cam_world @ T_world_obj
        normal = np.array([*rng.uniform(-0.3, 0.3, 2), 1.0])
        centre, radius = np.array([0.0, 0.0, rng.uniform(0.02, 0.2)]), rng.uniform(0.02, 0.06)
        C = g.project_circle(K, T_cam_obj, centre, normal, radius)
        # Sample the circle independently of project_circle's plane frame.
        n = normal / np.linalg.norm(normal)
        e1 = np.cross(n, [0.3, 0.9, 0.1])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
        pts_obj = centre + radius * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)
        uv_px = g.project_points(K, T_cam_obj, pts_obj)
        assert conic_distance_px(C, uv_px).max() < 1e-6
        rbox = g.conic_to_ellipse(C)
        assert conic_distance_px(g.ellipse_to_conic(rbox), uv_px).max() < 1e-6
        # The rbox ellipse is tight: its extreme points are reached by the samples.
        np.testing.assert_allclose(uv_px.min(0), (g.ellipse_to_polygon(rbox, 20000)).min(0), atol=1e-2)


def test_circle_centre_does_not_project_to_ellipse_centre():
    """Tilted view: the image of the circle's centre is the pole of the plane's vanishing line."""
    T_cam_world = look_at(np.array([0.0, -0.35, 0.3]), np.array([0.0, 0.0, 0.0]))
    centre, normal, radius = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), 0.08
    C = g.project_circle(K, T_cam_world, centre, normal, radius)
    ellipse_centre = g.conic_to_ellipse(C)[:2]
    centre_px = g.project_points(K, T_cam_world, centre[None])[0]
    offset = centre_px - ellipse_centre
    assert np.linalg.norm(offset) > 2.0  # measurable, pixels
    # Theory: vanishing line l = K^-T n_cam; the projected centre is the pole C^-1 l.
    n_cam = T_cam_world[:3, :3] @ normal
    pole = np.linalg.solve(C, np.linalg.solve(K.T, n_cam))
    np.testing.assert_allclose(centre_px, pole[:2] / pole[2], atol=1e-6)
    # The near half of the circle looks larger, so the ellipse centre lies nearer the camera (lower
    # in this image) than the projected centre: the offset runs along the tilt (image v), upward.
    assert abs(offset[0]) < 1e-6 and offset[1] < 0
    # Fronto-parallel view: the two centres coincide.
    T_front = np.diag([1.0, -1.0, -1.0, 1.0])  # looking straight down from 0.5 m above (0.05, 0.02)
    T_front[:3, 3] = -T_front[:3, :3] @ [0.05, 0.02, 0.5]
    C_front = g.project_circle(K, T_front, [0.1, 0.0, 0.0], normal, radius)
    np.testing.assert_allclose(
        g.conic_to_ellipse(C_front)[:2], g.project_points(K, T_front, np.array([[0.1, 0.0, 0.0]]))[0], atol=1e-9
    )


def test_project_circle_edge_on_raises():
    T = look_at(np.array([0.0, -0.5, 0.0]), np.array([0.0, 0.0, 0.0]))
    with pytest.raises(ValueError):
        g.project_circle(K, T, [0, 0, 0], [0, 0, 1], 0.05)


def test_plane_homography_maps_plane_points_like_project_points():
    rng = np.random.default_rng(5)
    T = random_pose(rng)
    xy = rng.uniform(-0.2, 0.2, (30, 2))
    x = g.plane_homography(K, T) @ np.c_[xy, np.ones(30)].T
    np.testing.assert_allclose((x[:2] / x[2]).T, g.project_points(K, T, np.c_[xy, np.zeros(30)]), atol=1e-9)


def test_ray_plane_points_cut_a_tilted_plane_through_its_normal():
    rng = np.random.default_rng(8)
    for _ in range(5):
        T_cam_world = random_pose(rng, (45, 89))
        tilt, azimuth, z0 = np.radians(rng.uniform(15, 40)), rng.uniform(0, 2 * np.pi), rng.uniform(0.0, 0.1)
        normal = 2.5 * np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
        xy = rng.uniform(-0.1, 0.1, (20, 2))
        pts = np.c_[xy, z0 - xy @ normal[:2] / normal[2]]  # on the plane through (0, 0, z0), any scale of normal
        uv = g.project_points(K, T_cam_world, pts)
        T_world_cam = np.linalg.inv(T_cam_world)
        np.testing.assert_allclose(g.ray_plane_points(K, T_world_cam, uv, z0, normal), pts, atol=1e-9)
        level = g.ray_plane_points(K, T_world_cam, uv, z0)  # the horizontal plane z = z0 instead
        assert np.abs(level[:, 2] - z0).max() < 1e-9 and np.abs(level - pts).max() > 0.01


def test_project_sphere_outline_is_the_tangency_circle():
    rng = np.random.default_rng(6)
    for _ in range(10):
        c = np.array([*rng.uniform(-0.2, 0.2, 2), rng.uniform(0.4, 1.0)])
        r = rng.uniform(0.02, 0.1)
        C = g.project_sphere(K, c, r)
        # Points X on the sphere whose ray is tangent: (X - c) . X = 0 -> a circle about c (1 - r^2/|c|^2).
        d = np.linalg.norm(c)
        n = c / d
        e1 = np.cross(n, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        t = np.linspace(0, 2 * np.pi, 500, endpoint=False)
        rim = c * (1 - r**2 / d**2) + (r * np.sqrt(d**2 - r**2) / d) * (
            np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2
        )
        assert np.abs(np.einsum("ni,ni->n", rim - c, rim)).max() < 1e-12
        assert conic_distance_px(C, g.project_points(K, np.eye(4), rim)).max() < 1e-6
        assert g.conic_to_ellipse(C)[2] > 0
    with pytest.raises(ValueError):
        g.project_sphere(K, [0.0, 0.0, 0.05], 0.1)


# --- maps of labels ---------------------------------------------------------------------------------


def random_similarity(rng, flip):
    A = g.affine_similarity(rng.uniform(0.3, 3), rng.uniform(-180, 180), rng.uniform(-200, 200, 2))
    return g.affine_flip_lr(640)[:, :2] @ A if flip else A


@pytest.mark.parametrize("flip", [False, True])
def test_transform_rbox_and_conic_agree_with_transformed_points(flip):
    rng = np.random.default_rng(7)
    for r in random_rbox(rng, 30):
        A = random_similarity(rng, flip)
        r2 = g.transform_rbox(r, A)
        boundary = g.ellipse_to_polygon(r, 64) @ A[:, :2].T + A[:, 2]
        assert conic_distance_px(g.ellipse_to_conic(r2), boundary).max() < 1e-7
        assert conic_distance_px(g.transform_conic(g.ellipse_to_conic(r), A), boundary).max() < 1e-7
        corners = g.rbox_to_polygon(r) @ A[:, :2].T + A[:, 2]
        assert same_corner_set(corners, g.rbox_to_polygon(r2), 1e-7)
    np.testing.assert_allclose(g.transform_rbox(random_rbox(rng, 5), A).shape, (5, 5))


def test_transform_conic_under_homography_and_rbox_refuses_shear():
    rng = np.random.default_rng(8)
    H = np.array([[1.1, 0.2, 5.0], [-0.1, 0.9, 3.0], [1e-4, 2e-4, 1.0]])
    r = random_rbox(rng)
    pts = g.ellipse_to_polygon(r, 64)
    x = np.c_[pts, np.ones(64)] @ H.T
    assert conic_distance_px(g.transform_conic(g.ellipse_to_conic(r), H), x[:, :2] / x[:, 2:]).max() < 1e-7
    with pytest.raises(ValueError):
        g.transform_rbox(r, [[1.0, 0.3, 0.0], [0.0, 1.0, 0.0]])


def test_the_flip_affine_follows_the_image_flip():
    h, w = 7, 11
    A = g.affine_flip_lr(w)
    for u, v in [(0, 0), (3, 5), (10, 6), (9, 1)]:
        img = np.zeros((h, w), np.uint8)
        img[v, u] = 255
        v2, u2 = np.argwhere(cv2.flip(img, 1) == 255)[0]
        np.testing.assert_allclose(A @ [u, v, 1.0], [u2, v2])


# --- polygons -----------------------------------------------------------------------------------------


def test_polygon_to_rbox_recovers_exact_rectangles_and_squares():
    rng = np.random.default_rng(9)
    boxes = random_rbox(rng, 60)
    boxes[:20, 3] = boxes[:20, 2]  # squares: angle defined mod 90 only
    for r in boxes:
        quad = g.rbox_to_polygon(r)
        for poly in (quad, quad[::-1], np.roll(quad, 1, axis=0)):
            fit = g.polygon_to_rbox(poly)
            np.testing.assert_allclose(fit[:4], g.normalize_rbox(r)[:4], rtol=1e-9, atol=1e-9)
            assert same_corner_set(g.rbox_to_polygon(fit), quad, 1e-7 * r[2])


def test_polygon_to_rbox_fits_perspective_quads():
    """Box top faces seen from 45..89 deg elevation: the fit covers the projected quad closely,
    better on average than cv2.minAreaRect."""
    rng = np.random.default_rng(10)
    ious, min_area_ious = [], []
    for _ in range(40):
        T = random_pose(rng, (45, 89))
        s, aspect = rng.uniform(0.02, 0.05), rng.choice([1.0, 1.5, 3.0])
        face = np.array([[-s * aspect, -s, 0.1], [s * aspect, -s, 0.1], [s * aspect, s, 0.1], [-s * aspect, s, 0.1]])
        quad = g.project_points(K, T, face)
        q = Polygon(quad)
        for rbox, out in ((g.polygon_to_rbox(quad), ious), (min_area_rbox(quad), min_area_ious)):
            fit = Polygon(g.rbox_to_polygon(rbox))
            out.append(q.intersection(fit).area / q.union(fit).area)
    assert min(ious) > 0.8
    assert np.mean(ious) > max(0.9, np.mean(min_area_ious))


def min_area_rbox(poly):
    (cx, cy), (w, h), angle = cv2.minAreaRect(poly.astype(np.float32))
    return np.array([cx, cy, w, h, angle])


def test_polygon_to_rbox_axes_of_a_near_square_follow_its_edges():
    """Near-square quads have isotropic inertia; the fitted angle still follows the edges (mod 90)."""
    rng = np.random.default_rng(12)
    for _ in range(30):
        angle = rng.uniform(-90, 90)
        quad = g.rbox_to_polygon([100.0, 80.0, 40.0, 40.0, angle])
        quad += rng.normal(0, 0.2, quad.shape)  # a slightly skewed, slightly non-square face
        edge = quad[2] - quad[1]
        edge_angle = np.degrees(np.arctan2(edge[1], edge[0]))
        assert abs(g.angle_diff_deg(g.polygon_to_rbox(quad)[4], edge_angle, period=90.0)) < 1.5


def test_polygon_area_matches_shapely():
    rng = np.random.default_rng(11)
    pts = rng.uniform(0, 100, (12, 2))
    hull = cv2.convexHull(pts.astype(np.float32))[:, 0].astype(float)
    assert abs(g.polygon_area(hull) - Polygon(hull).area) < 1e-6
    assert abs(g.polygon_area(hull[::-1]) - Polygon(hull).area) < 1e-6


# --- angles -----------------------------------------------------------------------------------------


def test_angle_diff_and_period():
    assert g.angle_diff_deg(89.0, -89.0) == pytest.approx(-2.0)
    assert g.angle_diff_deg(-89.0, 89.0) == pytest.approx(2.0)
    assert g.angle_diff_deg(10.0, 95.0, period=90.0) == pytest.approx(5.0)
    assert g.angle_diff_deg(10.0, 70.0, period=0.0) == 0.0
    d = g.angle_diff_deg(np.linspace(-720, 720, 1001), 33.0)
    assert np.all((d >= -90) & (d < 90))
    np.testing.assert_allclose(np.mod(d - (np.linspace(-720, 720, 1001) - 33.0), 180.0) % 180.0, 0, atol=1e-9)
    np.testing.assert_array_equal(g.angle_period("rectangle", [10, 10], [5, 9.9]), [180.0, 90.0])
    np.testing.assert_array_equal(g.angle_period("ellipse", [10, 10], [5, 9.9]), [180.0, 0.0])
    with pytest.raises(ValueError):
        g.angle_period("triangle", 1, 1)


def test_clip_polygon_is_shapely_intersection_and_min_area_rbox_is_the_smallest_holding_box():
    rng = np.random.default_rng(12)
    frame = np.array([[-0.5, -0.5], [99.5, -0.5], [99.5, 79.5], [-0.5, 79.5]])
    for _ in range(50):
        rbox = np.array([rng.uniform(-10, 110), rng.uniform(-10, 90), rng.uniform(5, 80), rng.uniform(5, 40),
                         rng.uniform(-90, 90)])
        expected = Polygon(g.rbox_to_polygon(rbox)).intersection(Polygon(frame))
        visible = g.clip_polygon(g.rbox_to_polygon(rbox), frame)
        assert (g.polygon_area(visible) if len(visible) >= 3 else 0.0) == pytest.approx(expected.area, abs=1e-9)
        if expected.area < 1.0:
            continue
        box = g.min_area_rbox(visible)
        assert box[2] >= box[3] and -90 <= box[4] < 90
        held = Polygon(g.rbox_to_polygon(box))
        assert expected.difference(held).area < 1e-9 * expected.area
        assert held.area == pytest.approx(expected.minimum_rotated_rectangle.area, rel=1e-9)


def test_median_rbox_takes_angles_modulo_the_shapes_period():
    boxes = np.array([[10, 20, 40, 20, 89.0], [11, 21, 42, 19, -89.0], [12, 19, 41, 22, -87.0]])
    np.testing.assert_allclose(g.median_rbox(boxes), [11, 20, 41, 20, -89.0])  # not 89 - 89 - 87 over 3
    squares = np.array([[0, 0, 30, 30, 44.0], [0, 0, 30, 30, -44.0], [0, 0, 30, 30, 45.0]])
    assert abs(g.angle_diff_deg(g.median_rbox(squares, period=90.0)[4], 45.0, 90.0)) < 1e-9


def test_segment_distances_against_brute_force_sampling():
    rng = np.random.default_rng(3)
    for dim in (2, 3):
        a, b = rng.normal(size=dim), rng.normal(size=dim)
        pts = rng.normal(scale=2.0, size=(50, dim))
        along = a + np.linspace(0.0, 1.0, 20001)[:, None] * (b - a)
        brute = np.min(np.linalg.norm(pts[:, None, :] - along[None], axis=2), axis=1)
        np.testing.assert_allclose(g.segment_distances(pts, a, b), brute, atol=1e-4)
    # a degenerate segment is its point
    np.testing.assert_allclose(g.segment_distances([[3.0, 4.0]], [0.0, 0.0], [0.0, 0.0]), [5.0])
