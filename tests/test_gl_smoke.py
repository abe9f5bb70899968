"""The GL stack works: pyrender on OSMesa draws a real frame with the expected pixels."""

import numpy as np
import trimesh

from synthgen.render.camera import intrinsics_matrix
from synthgen.render.renderer import Renderer, RenderAsset
from synthgen.scene import Camera, Light, Lighting, ObjectPose, Scene


def _square_scene(lighting):
    """A 0.2 m square in the table plane, coloured (200, 100, 50), seen straight down from 1 m."""
    square = trimesh.Trimesh(vertices=[[-.1, -.1, 0], [.1, -.1, 0], [.1, .1, 0], [-.1, .1, 0]],
                             faces=[[0, 1, 2], [0, 2, 3]])
    paint = np.tile([200, 100, 50, 255], (2, 1)).astype(np.uint8)
    square.visual = trimesh.visual.ColorVisuals(square, face_colors=paint)
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down -z, image x along world x
    T_world_cam[2, 3] = 1.0
    camera = Camera(intrinsics_matrix(300.0, 300.0, 70.3, 50.2), 160, 120, T_world_cam)
    return Scene(camera, (ObjectPose("square", np.eye(4)),), lighting), {"square": RenderAsset("square", square)}


def test_osmesa_renders_a_lit_square():
    lit = Lighting((Light((0.0, 0.0, -1.0), (1.0, 1.0, 1.0), 3.0),), (0.1, 0.1, 0.1))
    scene, assets = _square_scene(lit)
    frame = Renderer(supersample=1).render(scene, assets)
    assert frame.rgba.shape == (120, 160, 4) and frame.rgba.dtype == np.uint8
    assert frame.depth.shape == (120, 160) and frame.depth.dtype == np.float32
    # The square spans u in 70.3 +- 30 and v in 50.2 +- 30 (OpenCV pixels): exactly these pixel centres.
    inside = np.zeros((120, 160), bool)
    inside[21:81, 41:101] = True
    np.testing.assert_array_equal(frame.rgba[..., 3] == 255, inside)
    np.testing.assert_array_equal(frame.rgba[..., 3][~inside], 0)
    np.testing.assert_allclose(frame.depth[inside], 1.0, atol=1e-4)
    np.testing.assert_array_equal(frame.depth[~inside], 0.0)
    r, g, b = frame.rgba[50, 70, :3].astype(int)
    assert r > g > b > 30 and r > 150  # the lit paint, not black, not saturated white
    assert np.ptp(frame.rgba[inside][:, :3], axis=0).max() <= 2  # a flat, evenly lit square


def test_light_from_below_leaves_the_top_dark_and_brighter_light_is_brighter():
    def centre_pixel(direction, intensity):
        scene, assets = _square_scene(Lighting((Light(direction, (1.0, 1.0, 1.0), intensity),), (0.0, 0.0, 0.0)))
        return Renderer(supersample=1).render(scene, assets).rgba[50, 70, :3].astype(int)

    dim, bright, below = centre_pixel((0, 0, -1), 1.0), centre_pixel((0, 0, -1), 3.0), centre_pixel((0, 0, 1), 3.0)
    assert (bright > dim).all()
    assert below.max() < dim.min()
