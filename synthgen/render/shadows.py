"""Shadows of a scene's objects on the table (world z = 0) and on one another, as shading ratios.

The table is no mesh here -- a photo is -- and pyrender's own shadow mapping filters every fragment
with 36 shadow-map taps per light (on llvmpipe that more than doubles a frame's time), so shadows are
computed beside the render:

* a **light map** per directional light: one depth-only pass draws the objects' shadow casters
  (:func:`caster`: a convex object's simplified hull, a concave one's mesh coarsened) through an oblique
  projection along the light onto the table, so texel ``(row, col)`` is a table point ``q`` and its
  value the height of the highest object point on the light's line through ``q``. All lights share one
  table grid (:class:`TableGrid`), which covers every object's shadow and its surroundings;
* a table point is in a light's shadow where that light's map has an object over it; an object point
  (deprojected from the rendered depth) where the map's height over its light line is above it;
* a contact shadow (ambient occlusion): the blurred footprint of each object standing on the table
  darkens the ambient light around it.

The ratio a point's shading is multiplied by is what reaches it over what would reach it with no
object in the way. pyrender shades a surface of albedo ``a`` and normal ``n`` as ``a (A + sum_j E_j
max(0, n.l_j) / pi)`` (diffuse part; ambient ``A``, light ``j`` of radiance ``E_j`` from direction
``l_j``), so

    ratio = (A ao + sum_j s_j D_j) / (A + sum_j D_j),   D_j = E_j max(0, n.l_j) / pi,

with ``s_j`` the share of light ``j`` that is not blocked and ``ao`` the ambient share; per colour
channel, in linear light (a gamma-encoded pixel is multiplied by ``ratio ** (1 / GAMMA)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import trimesh

from synthgen.bullet import is_concave
from synthgen.geometry import affine_points
from synthgen.render.renderer import Renderer, RenderAsset
from synthgen.scene import Camera, Lighting, ObjectPose

GAMMA = 2.2                 # pyrender encodes its output as linear ** (1 / 2.2)
MAP_PX = 512                # the table grid's longer side, at most (texels)
MIN_TEXEL_M = 0.0005
GRID_MARGIN_M = 0.06        # room around the shadows for the contact shadows' blur
MIN_LIGHT_DROP = 0.1        # lights closer to the horizon than this (|d_z|) cast no shadow
MIN_SHADOW_SHARE = 0.4      # nor lights giving the table less than this share of the brightest one's light
SHADOW_BIAS_M = 0.003       # an object point is shadowed by surfaces more than this above its light line
AO_STRENGTH = 0.75          # the ambient light lost right beside an object standing on the table
AO_HEIGHT_M = 0.01          # an object this far above the table casts 1/e of the contact shadow
CASTER_CELL_M = 0.004      # concave shadow casters: vertices merged within cells of this size
AO_REACH = 0.35             # the contact shadow's blur, as a fraction of the footprint's equivalent radius


def caster(asset: RenderAsset, hull: trimesh.Trimesh) -> RenderAsset:
    """What casts ``asset``'s shadows: its simplified convex ``hull`` (a few hundred triangles instead of
    thousands; it holds the surface, so no surface point is shadowed by its own caster), or for a
    concave mesh (:func:`synthgen.bullet.is_concave`: a handle, a cup's inside) the mesh with its vertices
    merged within ``CASTER_CELL_M`` cells."""
    mesh = asset.mesh
    if not is_concave(mesh, mesh.convex_hull):
        return RenderAsset(f"{asset.name}/caster", hull)
    _, cluster = np.unique(np.floor(mesh.vertices / CASTER_CELL_M).astype(np.int64), axis=0, return_inverse=True)
    cluster = cluster.ravel()
    counts = np.bincount(cluster)
    vertices = np.stack([np.bincount(cluster, mesh.vertices[:, i]) for i in range(3)], axis=1) / counts[:, None]
    faces = cluster[mesh.faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    return RenderAsset(f"{asset.name}/caster", trimesh.Trimesh(vertices, np.unique(faces, axis=0), process=False))


@dataclass(frozen=True)
class TableGrid:
    """An axis-aligned grid of texels on the table: texel ``(row, col)`` is centred on the table point
    ``(x0 + (col + 1/2) texel, y1 - (row + 1/2) texel)`` (row 0 at the largest y, as GL's top row)."""

    x0: float
    y1: float
    texel: float
    width: int
    height: int

    @property
    def A_px_table(self) -> np.ndarray:
        """(3, 3): table ``(x, y, 1)`` -> texel ``(col, row, 1)``."""
        t = self.texel
        return np.array([[1 / t, 0.0, -self.x0 / t - 0.5], [0.0, -1 / t, self.y1 / t - 0.5], [0.0, 0.0, 1.0]])

    def clip_from_world(self, direction_world, z_range: tuple[float, float]) -> np.ndarray:
        """The oblique projection along ``direction_world`` onto this grid: clip x, y from the point's
        table shadow ``q = p_xy - p_z d_xy / d_z``, clip z falling with height over ``z_range``."""
        dx, dy, dz = direction_world
        hx, hy = self.width * self.texel / 2, self.height * self.texel / 2
        cx, cy = self.x0 + hx, self.y1 - hy
        zc, hz = (z_range[0] + z_range[1]) / 2, (z_range[1] - z_range[0]) / 2
        return np.array([[1 / hx, 0.0, -dx / dz / hx, -cx / hx],
                         [0.0, 1 / hy, -dy / dz / hy, -cy / hy],
                         [0.0, 0.0, -1 / hz, zc / hz],
                         [0.0, 0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class ShadowMaps:
    """The light maps of one scene on one table grid; ``heights[k]`` belongs to ``lights[k]`` (an index
    into the scene's lights), ``-inf`` where no object is over the texel."""

    grid: TableGrid
    lights: tuple[int, ...]
    heights: tuple[np.ndarray, ...]
    contact: np.ndarray    # (rows, cols) ambient share in [0, 1] on the table (1: nothing near)


def _corners_world(objects, assets) -> np.ndarray:
    """The corners of every object's mesh bounding box, in the world."""
    out = []
    for obj in objects:
        lo, hi = assets[obj.name].mesh.bounds
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        out.append(corners @ obj.T_world_obj[:3, :3].T + obj.T_world_obj[:3, 3])
    return np.concatenate(out)


def _table_shadow(points_world: np.ndarray, direction_world) -> np.ndarray:
    """``(N, 2)``: where the light shining along ``direction_world`` throws each point onto z = 0."""
    d = np.asarray(direction_world, dtype=np.float64)
    return points_world[:, :2] - points_world[:, 2:3] * (d[:2] / d[2])


def _contact_shadow(grid: TableGrid, objects, assets) -> np.ndarray:
    """The ambient share on the grid: one minus the blurred footprints of the objects near the table."""
    occlusion = np.zeros((grid.height, grid.width), np.float32)
    A = grid.A_px_table
    for obj in objects:
        pts = assets[obj.name].mesh.vertices @ obj.T_world_obj[:3, :3].T + obj.T_world_obj[:3, 3]
        weight = math.exp(-max(0.0, float(pts[:, 2].min())) / AO_HEIGHT_M)
        if weight < 0.05:
            continue
        hull = cv2.convexHull(affine_points(pts[:, :2], A).astype(np.float32))
        sigma = max(0.5, AO_REACH * math.sqrt(max(cv2.contourArea(hull), 1.0) / math.pi))
        # Draw and blur the footprint in its own window (3 sigma around it), at 2 fractional bits.
        x, y, w, h = cv2.boundingRect(hull)
        pad = int(math.ceil(3 * sigma)) + 1
        x0, y0 = max(0, x - pad), max(0, y - pad)
        x1, y1 = min(grid.width, x + w + pad), min(grid.height, y + h + pad)
        if x0 >= x1 or y0 >= y1:
            continue
        blob = np.zeros((y1 - y0, x1 - x0), np.float32)
        cv2.fillConvexPoly(blob, np.round((hull - [x0, y0]) * 4).astype(np.int32), weight, cv2.LINE_AA, shift=2)
        window = occlusion[y0:y1, x0:x1]
        np.maximum(window, cv2.GaussianBlur(blob, (0, 0), sigma), out=window)
    return 1.0 - AO_STRENGTH * np.clip(occlusion, 0.0, 1.0)


def shadow_maps(renderer: Renderer, objects: tuple[ObjectPose, ...], casters: dict[str, RenderAsset],
                lighting: Lighting) -> ShadowMaps:
    """Light maps of ``objects`` for the lights of ``lighting`` that cast a visible shadow: high enough
    over the horizon, and giving the table at least ``MIN_SHADOW_SHARE`` of the brightest one's light (a
    dimmer light's shadow darkens by a few per cent: not worth a depth pass). ``casters`` maps each
    object name to its shadow caster (:func:`caster`)."""
    assets = casters
    corners = _corners_world(objects, assets)
    on_table = [light.intensity * max(light.colour_rgb) * -light.direction_world[2] for light in lighting.lights]
    lights = tuple(k for k, light in enumerate(lighting.lights) if light.direction_world[2] < -MIN_LIGHT_DROP
                   and on_table[k] >= MIN_SHADOW_SHARE * max(on_table))
    shadows = [corners[:, :2]] + [_table_shadow(corners, lighting.lights[k].direction_world) for k in lights]
    lo = np.min([s.min(axis=0) for s in shadows], axis=0) - GRID_MARGIN_M
    hi = np.max([s.max(axis=0) for s in shadows], axis=0) + GRID_MARGIN_M
    texel = max(float((hi - lo).max()) / MAP_PX, MIN_TEXEL_M)
    size = np.ceil((hi - lo) / texel).astype(int)
    grid = TableGrid(float(lo[0]), float(hi[1]), texel, int(size[0]), int(size[1]))
    z_range = (float(corners[:, 2].min()) - 0.01, float(corners[:, 2].max()) + 0.01)
    heights = []
    for k in lights:
        window = renderer.draw_depth(objects, assets, grid.clip_from_world(lighting.lights[k].direction_world, z_range),
                                     grid.width, grid.height)
        zc, hz = (z_range[0] + z_range[1]) / 2, (z_range[1] - z_range[0]) / 2
        heights.append(np.where(window < 1.0, zc - (2.0 * window - 1.0) * hz, -np.inf).astype(np.float32))
    return ShadowMaps(grid, lights, tuple(heights), _contact_shadow(grid, objects, assets))


def _direct(lighting: Lighting, k: int, cos_incidence) -> np.ndarray:
    """``D_k``: light k's diffuse contribution per unit albedo, ``(..., 3)``."""
    light = lighting.lights[k]
    E = light.intensity * np.asarray(light.colour_rgb, dtype=np.float32)
    return np.maximum(np.asarray(cos_incidence, dtype=np.float32), 0.0)[..., None] * (E / math.pi)


def table_ratio(maps: ShadowMaps, lighting: Lighting, penumbra_rad: float) -> np.ndarray:
    """``(rows, cols, 3)`` shading ratio of the table on the grid. A shadow's edge is blurred by the
    penumbra of a light ``penumbra_rad`` across at the typical height of what casts it."""
    heights_of = dict(zip(maps.lights, maps.heights))
    shares, weights = [maps.contact], [np.asarray(lighting.ambient_rgb, dtype=np.float32)]  # share of each term
    unlit = weights[0].copy()
    for k, light in enumerate(lighting.lights):
        D = _direct(lighting, k, -light.direction_world[2])
        unlit = unlit + D
        covered = np.isfinite(heights_of[k]) if k in heights_of else None
        if covered is None or not covered.any():  # a light that casts no shadow here
            shares.append(np.ones_like(maps.contact))
        else:
            typical = float(np.median(heights_of[k][covered]))
            sigma = max(0.5, math.tan(penumbra_rad / 2) * typical / maps.grid.texel)
            shares.append(cv2.GaussianBlur((~covered).astype(np.float32), (0, 0), sigma))
        weights.append(D)
    ratio = np.empty((*maps.contact.shape, 3), np.float32)
    for c in range(3):  # per channel, a weighted sum of single-channel maps
        channel = ratio[..., c]
        channel[...] = shares[0] * np.float32(weights[0][c] / unlit[c])
        for share, weight in zip(shares[1:], weights[1:]):
            channel += share * np.float32(weight[c] / unlit[c])
    return ratio


#: ratio (0..255 for 0..1) -> the factor a gamma-encoded pixel is multiplied by, 0..255 for 0..1
_ENCODED_FACTOR = np.round(255.0 * (np.arange(256) / 255.0) ** (1.0 / GAMMA)).astype(np.uint8)


def encoded_factor(ratio: np.ndarray) -> np.ndarray:
    """uint8 ``255 ratio ** (1 / GAMMA)``: the ratio as a factor on gamma-encoded pixels (255: none)."""
    return cv2.LUT(cv2.convertScaleAbs(ratio, alpha=255.0), _ENCODED_FACTOR)


def table_factor_image(maps: ShadowMaps, ratio_grid: np.ndarray, camera: Camera) -> np.ndarray:
    """The grid's table ratio as the camera sees the table, as :func:`encoded_factor`: ``(H, W, 3)``
    uint8, 255 off the grid and above the horizon."""
    R, t = camera.T_cam_world[:3, :3], camera.T_cam_world[:3, 3]
    H_img_table = camera.K @ np.column_stack([R[:, 0], R[:, 1], t])
    H_img_px = H_img_table @ np.linalg.inv(maps.grid.A_px_table)
    out = cv2.warpPerspective(encoded_factor(ratio_grid), H_img_px, (camera.width, camera.height),
                              flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(255, 255, 255))
    # Pixels whose ray never meets the table map through the homography's other sheet: no shadow there.
    w = np.linalg.inv(H_img_table)[2]
    u, v = np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64)
    ahead = w[0] * u[None, :] + w[1] * v[:, None] + w[2] > 0  # 1 / z_cam of the table point
    out[~ahead] = 255
    return out


def object_shadows(maps: ShadowMaps, lighting: Lighting, camera: Camera, depth: np.ndarray,
                   covered: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The objects' pixels (``covered``) in another object's shadow: ``(N, 2)`` pixels ``(u, v)`` and
    their ``(N, 3)`` shading ratios -- the share of each light that reaches the surface point seen
    there (heights interpolated bilinearly between texels, so shadow edges are not stair-stepped)."""
    none = np.zeros((0, 2), int), np.zeros((0, 3), np.float32)
    if not covered.any():
        return none
    x, y, w, h = cv2.boundingRect(covered.astype(np.uint8))
    window = camera.window(x, y, w, h)
    z = depth[y:y + h, x:x + w].astype(np.float32)
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    R, t = camera.T_world_cam[:3, :3].astype(np.float32), camera.T_world_cam[:3, 3].astype(np.float32)
    xc, yc = (u - window.cx) / window.fx * z, (v - window.cy) / window.fy * z
    pts = [R[i, 0] * xc + R[i, 1] * yc + R[i, 2] * z + t[i] for i in range(3)]  # world x, y, z images
    Ap = maps.grid.A_px_table
    floor = np.float32(-1000.0 * maps.grid.texel)  # "nothing over this texel": far below any point
    reach = []
    for k, heights in zip(maps.lights, maps.heights):
        d = lighting.lights[k].direction_world
        col = (pts[0] - pts[2] * np.float32(d[0] / d[2])) * np.float32(Ap[0, 0]) + np.float32(Ap[0, 2])
        row = (pts[1] - pts[2] * np.float32(d[1] / d[2])) * np.float32(Ap[1, 1]) + np.float32(Ap[1, 2])
        over = cv2.remap(np.where(np.isfinite(heights), heights, floor), col, row, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=float(floor))
        reach.append(over <= pts[2] + np.float32(SHADOW_BIAS_M))
    shadowed = covered[y:y + h, x:x + w] & ~np.logical_and.reduce(reach)
    sv, su = np.nonzero(shadowed)
    if len(su) == 0:
        return none
    # Normals where they matter only: central differences of the deprojected points (one-sided at the border).
    P = np.stack(pts, axis=-1)
    left, right = P[sv, np.maximum(su - 1, 0)], P[sv, np.minimum(su + 1, w - 1)]
    up, down = P[np.maximum(sv - 1, 0), su], P[np.minimum(sv + 1, h - 1), su]
    n = np.cross(down - up, right - left)
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    n *= -np.sign(np.einsum("ij,ij->i", n, P[sv, su] - camera.T_world_cam[:3, 3]))[:, None]  # toward the camera
    A = np.asarray(lighting.ambient_rgb, dtype=np.float32)
    lit, unlit = A.copy(), A.copy()
    reach_of = dict(zip(maps.lights, reach))
    for k, light in enumerate(lighting.lights):
        D = _direct(lighting, k, n @ -np.asarray(light.direction_world, np.float32))
        unlit = unlit + D
        lit = lit + (reach_of[k][sv, su][:, None] * D if k in reach_of else D)
    return np.column_stack([x + su, y + sv]), lit / unlit
