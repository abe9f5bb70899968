"""Scene mode (``render --mode scene``): image ``i`` is one 3D scene drawn from ``default_rng([seed, i])`` alone.

1. **Objects**: ``--objects-per-image`` library objects (some of them procedural cans and boxes with
   ``--procedural-objects``; plus any unlabelled extras, :meth:`SceneImageMaker.extra_items`), each from
   one of its stable poses (half of them the canonical one), dropped in a cluster and settled by pybullet (:mod:`synthgen.render.scene_settle`): they touch,
   lean, lie on their side or on one another.
2. **Backdrop and camera**: a background photo. A *posed* photo (:mod:`synthgen.dataset.backdrops`:
   ``capture-sim`` output, or any photo with a camera file) gives the camera and the table; the cluster
   stands on a table point the photo shows. A *plain* photo gets a camera drawn from the viewpoint
   distribution (``--elevation``, ``--distance``, ``--roll``, the ``--camera`` intrinsics) looking at
   the cluster, and is then either the camera's backdrop (``--plain-photo backdrop``: a random view of
   it, as paste mode's backgrounds) or the table's texture (``texture``: seen in the camera's perspective).
3. **Render**: pyrender on OSMesa renders the objects whole from that camera (colour, depth, a mask per
   object) under random directional lights; the table is a shadow catcher: the objects' shadows and
   contact shadows (:mod:`synthgen.render.shadows`) multiply the photo, and the shadows of objects on
   one another multiply the objects. Edges are smoothed over one pixel (no supersampling: speed).
4. **Labels**: each labelled object's faces through the label projector
   (:func:`synthgen.render.labels.label_faces`) with the rendered depth, counted visible where the
   object's own mask is seen: occlusion by other objects, by the photo's nearer surfaces and by the
   image border. Every label is exact for the image's K, which the record carries.

Appearance is drawn per object and image as paste mode's is, with two economies that keep one GL mesh
per object: gloss is a material uniform (the renderer sets it per draw), the hue shift turns the hue
of the object's rendered pixels instead of its texture's; a scan without texture takes its procedural
texture from a bank of ``TEXTURE_BANK`` seeds drawn from ``[seed, name]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from PIL import Image

from synthgen.dataset import coco
from synthgen.dataset.augment import encode, photometric
from synthgen.dataset.backdrops import fit_to_size, has_camera, load_posed
from synthgen.dataset.backgrounds import BackgroundSet, sample_background
from synthgen.dataset.composite import Label
from synthgen.dataset.config import RenderConfig
from synthgen.dataset.pipeline import (BACKGROUND_STREAM, PROCEDURAL_STREAM, ImageMaker, Inputs, _name_seed,
                                       pick_background, pick_object)
from synthgen.geometry import ray_plane_points
from synthgen.meshes import LibraryEntry
from synthgen.meshes.primitive import Primitive
from synthgen.meshes.procedural import ProceduralObject
from synthgen.render.appearance import FIXED_APPEARANCE, rotate_hue, sample_appearance
from synthgen.render.labels import label_faces, label_window
from synthgen.render.lighting import matched_to_photo, sample_lighting
from synthgen.render.renderer import RenderAsset, asset_cache, load_asset, shared_renderer
from synthgen.render.scene_settle import RigidBody, drop_poses, rigid_body, settle
from synthgen.render.shadows import caster, encoded_factor, object_shadows, shadow_maps, table_factor_image, table_ratio
from synthgen.render.sprites import resting_pose, sample_stable_pose
from synthgen.render.viewpoints import sample_viewpoint
from synthgen.scene import Appearance, Camera, ObjectPose, Scene

SUPERSAMPLE = 1
TEXTURE_BANK = 4
TEXTURE_MAX_PX = 1024        # scene textures are shrunk to this (an object rarely spans more pixels)
TARGET_SIGMA_M = 0.05        # the camera looks at the cluster's centre moved by this much (normal, per axis)
PENUMBRA_RAD = (0.01, 0.08)  # angular size of a light: its shadows' penumbrae
PHOTO_TABLE_TOLERANCE = 0.02  # a posed photo's pixel is table where its depth is within 2 % (>= 1 cm) of the plane's
TEXTURE_SPAN_M = (0.5, 1.5)  # --plain-photo texture: the photo's longer side covers this much of the table
MIN_TABLE_SHARE = 0.05       # a posed photo showing less of its table than this is used as a plain one
EDGE_BLUR_PX = 0.6           # silhouette edges: the blur that stands in for supersampling


@dataclass(frozen=True, eq=False)
class SceneItem:
    """One object to drop into a scene. ``primitive`` None: unlabelled (a distractor); ``appearance``
    picks its GL mesh (gloss, procedural texture), ``hue_shift`` turns its rendered pixels' hue."""

    asset: RenderAsset
    primitive: Primitive | None
    appearance: Appearance
    hue_shift: float
    resting: np.ndarray  # T_world_obj resting on the table (z = 0), centred on the origin


def texture_bank(config: RenderConfig, entry: LibraryEntry | ProceduralObject) -> list[int | None]:
    """Procedural texture seeds of an object whose scan lost its texture, or of any object under
    ``--realism textures`` (``[None]`` for the others)."""
    if config.appearance == "fixed" or (entry.primitive.texture != "missing"
                                        and "textures" not in config.realism_effects):
        return [None]
    rng = np.random.default_rng([config.seed, _name_seed(entry.name), 0x5CE7E])
    return [int(rng.integers(0, 2**31 - 1)) for _ in range(TEXTURE_BANK)]


def scene_asset(entry: LibraryEntry | ProceduralObject) -> RenderAsset:
    """The object's render asset with its texture shrunk to at most ``TEXTURE_MAX_PX`` a side."""
    asset = load_asset(entry)
    visual = asset.mesh.visual
    if visual.kind != "texture":
        return asset
    material = visual.material
    attribute = "baseColorTexture" if hasattr(material, "baseColorTexture") else "image"
    image = getattr(material, attribute, None)
    if image is not None and max(image.size) > TEXTURE_MAX_PX:
        scale = TEXTURE_MAX_PX / max(image.size)
        setattr(material, attribute, image.resize((max(1, round(image.size[0] * scale)),
                                                   max(1, round(image.size[1] * scale))), Image.BILINEAR))
    return asset


def _edge_smoothed(image: np.ndarray, ids: np.ndarray, blur_px: float) -> np.ndarray:
    """``image`` with the pixels on either side of every silhouette edge (a change of object id, the
    backdrop being id 0) replaced by a 3 x 3 Gaussian blur: anti-aliasing without supersampling; and
    where the backdrop is softer than that (``blur_px``), the objects and their edges blurred as much."""
    kernel = np.ones((3, 3), np.uint8)
    edge = cv2.dilate(ids, kernel) != cv2.erode(ids, kernel)
    sigma = max(EDGE_BLUR_PX, blur_px)
    if sigma > EDGE_BLUR_PX:
        edge |= ids > 0
    if not edge.any():
        return image
    x, y, w, h = cv2.boundingRect(edge.astype(np.uint8))
    pad = int(math.ceil(3 * sigma)) + 1
    x0, y0, x1, y1 = max(0, x - pad), max(0, y - pad), min(image.shape[1], x + w + pad), min(image.shape[0], y + h + pad)
    window = image[y0:y1, x0:x1]
    blurred = cv2.GaussianBlur(window, (3, 3) if sigma == EDGE_BLUR_PX else (0, 0), sigma)
    out = image.copy()
    cv2.copyTo(blurred, edge[y0:y1, x0:x1].astype(np.uint8), out[y0:y1, x0:x1])  # in place: a view of out
    return out


def _table_depth(camera: Camera) -> np.ndarray:
    """``(H, W)`` depth along the optical axis of the table plane z = 0 at each pixel (0 where never)."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    R, height = camera.T_world_cam[:3, :3], camera.T_world_cam[2, 3]
    down = R[2, 0] * (u - camera.cx) / camera.fx + R[2, 1] * (v - camera.cy) / camera.fy + R[2, 2]
    t = np.divide(-height, down, out=np.zeros_like(down), where=down < -1e-9)
    return t


def scene_labels(scene: Scene, primitives: dict[str, Primitive], depth: np.ndarray, masks: np.ndarray,
                 min_visible: float) -> list[Label]:
    """Labels of the labelled objects' faces seen in ``scene``'s render (``depth``, per-object ``masks``):
    projected exactly through its camera, visibility the share of the face's projected area seen as the
    object itself (not hidden by itself, by other objects, or outside the image); faces not seen, seen less
    than ``min_visible``, or centred outside the image, are left out."""
    camera, labels = scene.camera, []
    for k, obj in enumerate(scene.objects):
        if not obj.labelled:
            continue
        primitive = primitives[obj.name]
        window = label_window(camera, primitive, camera.T_cam_world @ obj.T_world_obj)
        if window is None:
            continue
        x0, y0, x1, y1 = window
        shift = np.array([x0, y0], dtype=np.float64)
        for face in label_faces(primitive, obj.T_world_obj, camera.window(x0, y0, x1 - x0, y1 - y0),
                                depth[y0:y1, x0:x1]):
            seen = np.count_nonzero(face.visible & masks[k, y0:y1, x0:x1])
            visibility = min(1.0, seen / face.area_px) if face.area_px > 0 else 0.0
            rbox = face.rbox.copy()
            rbox[:2] += shift
            inside = -0.5 <= rbox[0] <= camera.width - 0.5 and -0.5 <= rbox[1] <= camera.height - 0.5
            if seen and visibility >= min_visible and inside:
                labels.append(Label(obj.name, face.name, face.shape, rbox, face.polygon_px + shift, visibility))
    return labels


def _homography_jacobian(H: np.ndarray, xy) -> np.ndarray:
    """(2, 2) derivative of the homography ``H`` at point ``xy``."""
    x, y = xy
    num, w = H[:2] @ [x, y, 1.0], H[2] @ [x, y, 1.0]
    return (H[:2, :2] * w - np.outer(num, H[2, :2])) / w**2


def enlargement_blur_px(magnification: float) -> float:
    """The Gaussian blur (sigma, px) that a photo enlarged ``magnification`` times has and a render
    lacks: a photo pixel's footprint (sigma 1/2 photo px) seen at the output's scale, less the output
    pixel's own. Objects get it too, so they are no sharper than the photo they stand on."""
    return 0.5 * math.sqrt(max(magnification, 1.0) ** 2 - 1.0)


def _table_pixels(camera: Camera, depth_m: np.ndarray | None) -> np.ndarray:
    """Pixels that show the table z = 0: the plane is ahead, and the photo's depth (if any) agrees with it."""
    plane = _table_depth(camera)
    table = plane > 0
    if depth_m is not None:
        table &= (depth_m <= 0) | (np.abs(depth_m - plane) < np.maximum(0.01, PHOTO_TABLE_TOLERANCE * plane))
    return table


@dataclass(frozen=True, eq=False)
class Backdrop:
    """What an image is rendered over: the photo fitted to the camera, and what is known of its light."""

    image: np.ndarray            # (H, W, 3) BGR uint8
    camera: Camera
    depth_m: np.ndarray | None   # a posed photo's own depth (0 = unknown)
    blur_px: float = 0.0         # how much softer than a render the photo is (enlargement_blur_px)
    light_toward_world: tuple[float, float, float] | None = None
    photo_share: float = 1.0     # of the image, the share that shows the photo (not its mirror image)
    table: np.ndarray | None = None  # a posed photo's pixels that show its table (None: wherever the plane is)


class SceneImageMaker:
    """Makes scene-mode images of one configuration (one per worker process: it holds meshes and bodies)."""

    def __init__(self, config: RenderConfig, inputs: Inputs | None = None):
        self.config = config
        self.inputs = inputs or ImageMaker.check_inputs(config)
        self.camera = config.camera_model
        self.names = [e.name for e in self.inputs.entries]
        self.entries = {e.name: e for e in self.inputs.entries}
        self.entries.update({o.name: o for objects in self.inputs.procedural.values() for o in objects})
        self.textures = {name: texture_bank(config, e) for name, e in self.entries.items()}
        self.renderer = shared_renderer(SUPERSAMPLE)
        self._assets = asset_cache()
        self._bodies: dict[str, RigidBody] = {}
        self._casters: dict[str, RenderAsset] = {}
        self._posed = tuple(has_camera(p) for p in self.inputs.backgrounds.paths)

    def asset(self, name: str) -> RenderAsset:
        return self._assets.get(name, lambda: scene_asset(self.entries[name]))

    def body(self, asset: RenderAsset) -> RigidBody:
        if asset.name not in self._bodies:
            self._bodies[asset.name] = rigid_body(asset.name, asset.mesh)
        return self._bodies[asset.name]

    def caster(self, asset: RenderAsset) -> RenderAsset:
        if asset.name not in self._casters:
            hull = trimesh.Trimesh(self.body(asset).hull_vertices).convex_hull
            self._casters[asset.name] = caster(asset, hull)
        return self._casters[asset.name]

    def items(self, index: int, rng: np.random.Generator) -> list[SceneItem]:
        """The labelled objects of scene ``index``: library objects, some of them procedural ones with
        ``--procedural-objects`` (:func:`~synthgen.dataset.pipeline.pick_object`)."""
        cfg, out = self.config, []
        procedural = self.inputs.procedural[cfg.split_of(index)]
        mix_rng = np.random.default_rng([cfg.seed, index, PROCEDURAL_STREAM])
        for _ in range(int(rng.integers(cfg.objects_per_image[0], cfg.objects_per_image[1] + 1))):
            name = pick_object(self.names, procedural, cfg.procedural_objects, rng, mix_rng)
            primitive = self.entries[name].primitive
            pose = 0 if rng.random() < 0.5 else sample_stable_pose(primitive, rng)
            bank = self.textures[name]
            texture = bank[int(rng.integers(len(bank)))]
            if cfg.appearance == "fixed":
                appearance, hue = FIXED_APPEARANCE, 0.0
            else:
                drawn = sample_appearance(rng, retextured="textures" in cfg.realism_effects)
                appearance = Appearance(gloss=drawn.gloss, texture_seed=texture, retextured=drawn.retextured)
                hue = drawn.hue_shift
            out.append(SceneItem(self.asset(name), primitive, appearance, hue, resting_pose(primitive, pose)))
        return out

    def extra_items(self, rng: np.random.Generator) -> list[SceneItem]:
        """Unlabelled objects dropped with the library's: none here. A distractor source returns
        :class:`SceneItem` s with ``primitive=None`` (asset names distinct from the library's: bodies and
        shadow casters are kept by name); they settle, render, occlude and cast shadows like any object,
        and the scene record marks them ``labelled=False``, so they get no label."""
        return []

    # ------------------------------------------------------------------------------------------ backdrop

    def _posed_backdrop(self, index: int, rng: np.random.Generator) -> Backdrop | None:
        """Background ``index`` with its camera and table, or None where no table is seen in it (its
        depth holds no plane, or the plane is not in view): it is then used as a plain photo."""
        backgrounds = self.inputs.backgrounds
        photo = load_posed(backgrounds.paths[index], backgrounds.load(index), rng)
        if photo is None:
            return None
        photo = fit_to_size(photo, (self.camera.width, self.camera.height))
        table = _table_pixels(photo.camera, photo.depth_m)
        if table.mean() < MIN_TABLE_SHARE:
            return None
        return Backdrop(photo.image, photo.camera, photo.depth_m, enlargement_blur_px(photo.magnification),
                        photo.light_toward_world, table=table)

    @staticmethod
    def _cluster_centre(backdrop: Backdrop, rng: np.random.Generator) -> np.ndarray:
        """A point of a posed photo's table, seen in its middle 60 % where it can be."""
        cam, table = backdrop.camera, backdrop.table
        h, w = table.shape
        middle = np.zeros_like(table)
        middle[int(0.2 * h):int(0.8 * h), int(0.2 * w):int(0.8 * w)] = True
        v, u = np.nonzero(table & middle)
        if len(u) == 0:
            v, u = np.nonzero(table)
        k = int(rng.integers(len(u)))
        return ray_plane_points(cam.K, cam.T_world_cam, np.array([[u[k], v[k]]], float), 0.0)[0]

    def _plain_backdrop(self, index: int, camera: Camera, centre_xy: np.ndarray, rng: np.random.Generator) -> Backdrop:
        """A plain photo as the backdrop of ``camera`` or (``--plain-photo texture``) as the texture of the
        table about ``centre_xy``, seen through ``camera``."""
        size = (camera.width, camera.height)
        one = BackgroundSet((self.inputs.backgrounds.paths[index],))
        photo = one.load(0)
        h, w = photo.shape[:2]
        if self.config.plain_photo == "backdrop":  # enlarged at least as much as its whole frame would be
            return Backdrop(sample_background(one, size, rng), camera, None,
                            enlargement_blur_px(max(size[0] / w, size[1] / h)))
        span = float(rng.uniform(*TEXTURE_SPAN_M)) / max(h, w)  # metres per photo pixel
        angle = float(rng.uniform(0.0, 2 * math.pi))
        c, s = math.cos(angle) * span, math.sin(angle) * span
        centre = centre_xy + rng.normal(0.0, 0.1, 2)
        A_table_photo = np.array([[c, -s, centre[0] - c * w / 2 + s * h / 2],
                                  [s, c, centre[1] - s * w / 2 - c * h / 2], [0.0, 0.0, 1.0]])
        R, t = camera.T_cam_world[:3, :3], camera.T_cam_world[:3, 3]
        H_img_photo = camera.K @ np.column_stack([R[:, 0], R[:, 1], t]) @ A_table_photo
        image = cv2.warpPerspective(photo, H_img_photo, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        inside = cv2.warpPerspective(np.ones((h, w), np.uint8), H_img_photo, size, flags=cv2.INTER_NEAREST)
        # Enlargement at the image centre: the square root of the warp's area scale there.
        centre_px = np.linalg.solve(H_img_photo, [camera.cx, camera.cy, 1.0])
        J = _homography_jacobian(H_img_photo, centre_px[:2] / centre_px[2])
        return Backdrop(image, camera, None, enlargement_blur_px(math.sqrt(abs(np.linalg.det(J)))),
                        photo_share=float(inside.mean()))

    # ------------------------------------------------------------------------------------------ scene

    def _background(self, index: int, rng: np.random.Generator) -> int:
        """The background of image ``index``, drawn first from its generator among its split's own
        (:func:`~synthgen.dataset.pipeline.pick_background`)."""
        cfg = self.config
        return pick_background(self.inputs, cfg.split_of(index), cfg.procedural_backgrounds, rng,
                               np.random.default_rng([cfg.seed, index, BACKGROUND_STREAM]))

    def scene(self, index: int) -> tuple[Scene, Backdrop, list[SceneItem], float, np.random.Generator]:
        """Image ``index``'s settled scene, its backdrop, items, light size and the generator drawn so far."""
        cfg = self.config
        rng = np.random.default_rng([cfg.seed, index])
        background = self._background(index, rng)
        items = self.items(index, rng) + self.extra_items(rng)
        bodies = [self.body(item.asset) for item in items]
        poses = settle(bodies, drop_poses(bodies, [item.resting for item in items], rng))
        backdrop = self._posed_backdrop(background, rng) if self._posed[background] else None
        if backdrop is not None:
            centre = self._cluster_centre(backdrop, rng)
            shift = np.eye(4)
            shift[:2, 3] = centre[:2]
            poses = [shift @ T for T in poses]
            camera = backdrop.camera
        else:
            mean_xy = np.mean([T[:2, 3] for T in poses], axis=0)
            heights = [float(item.primitive.size_m[2]) if item.primitive is not None else 0.05 for item in items]
            target = np.array([*(mean_xy + rng.normal(0.0, TARGET_SIGMA_M, 2)), 0.5 * float(np.median(heights))])
            camera = self.camera.posed(sample_viewpoint(cfg.view_spec, rng).T_world_cam(target))
            backdrop = self._plain_backdrop(background, camera, mean_xy, rng)
        lighting = matched_to_photo(sample_lighting(rng), backdrop.image, rng, backdrop.light_toward_world)
        penumbra = float(rng.uniform(*PENUMBRA_RAD))
        objects = tuple(ObjectPose(item.asset.name, T, item.appearance, item.primitive is not None)
                        for item, T in zip(items, poses))
        return Scene(camera, objects, lighting), backdrop, items, penumbra, rng

    def compose(self, index: int) -> tuple[np.ndarray, list[Label], Scene, np.random.Generator]:
        """Image ``index`` before augmentation (BGR uint8), its labels, its scene and the generator."""
        scene, backdrop, items, penumbra, rng = self.scene(index)
        camera = scene.camera
        assets = {item.asset.name: item.asset for item in items}
        render = self.renderer.render(scene, assets)
        masks = render.masks.copy()
        if backdrop.depth_m is not None:  # the photo's own surfaces in front of an object hide it
            photo = backdrop.depth_m
            masks &= ~((photo > 0) & (photo < render.depth - np.maximum(0.01, PHOTO_TABLE_TOLERANCE * photo)))[None]
        covered = masks.any(axis=0)

        maps = shadow_maps(self.renderer, scene.objects, {item.asset.name: self.caster(item.asset) for item in items},
                           scene.lighting)
        factor = table_factor_image(maps, table_ratio(maps, scene.lighting, penumbra), camera)
        if backdrop.table is not None:
            factor[~backdrop.table] = 255
        image = cv2.multiply(backdrop.image, factor[..., ::-1], scale=1.0 / 255.0)

        objects = cv2.cvtColor(render.rgba[..., :3], cv2.COLOR_RGB2BGR)
        for k, item in enumerate(items):
            if item.hue_shift != 0.0 and masks[k].any():
                objects[masks[k]] = rotate_hue(objects[masks[k], ::-1], item.hue_shift)[:, ::-1]
        pixels, ratio = object_shadows(maps, scene.lighting, camera, render.depth, covered)
        if len(pixels):
            u, v = pixels[:, 0], pixels[:, 1]
            factor_bgr = encoded_factor(np.ascontiguousarray(ratio[:, None, ::-1]))
            objects[v, u] = cv2.multiply(objects[v, u][:, None], factor_bgr, scale=1.0 / 255.0)[:, 0]
        cv2.copyTo(objects, covered.astype(np.uint8), image)
        ids = np.zeros(covered.shape, np.uint8)
        for k in range(len(items)):
            ids[masks[k]] = k + 1
        image = _edge_smoothed(image, ids, backdrop.blur_px)
        primitives = {item.asset.name: item.primitive for item in items if item.primitive is not None}
        return image, scene_labels(scene, primitives, render.depth, masks, self.config.least_visible), scene, rng

    def make(self, index: int) -> tuple[bytes, dict]:
        """Image ``index``: its file bytes and its label record (COCO fields, ids to be given)."""
        cfg = self.config
        image, labels, scene, rng = self.compose(index)
        if cfg.camera_effects:
            image = photometric(image, rng, cfg.camera_effects)
        data = encode(image, cfg.image_format, "jpeg" in cfg.camera_effects, rng)
        camera = scene.camera
        annotations = [a for a in (coco.annotation(label, camera.width, camera.height, ignore=cfg.ignored(label))
                                   for label in labels) if a is not None]
        record = {"id": index + 1, "split": cfg.split_of(index), "file_name": f"{index:06d}.{cfg.image_format}",
                  "width": camera.width, "height": camera.height,
                  "camera": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy},
                  "background": self.inputs.backgrounds.paths[self._background(index, np.random.default_rng(
                      [cfg.seed, index]))].name,
                  "annotations": annotations, "scene": scene.to_json()}
        return data, record
