"""Geometry shared by every stage: conics, projections, rotated boxes, IoU, NMS and the angle convention.

This package imports nothing else of the project; labels, the detector's loss and NMS, evaluation and
grasping all call it, so a convention is written once, here.

Conventions
-----------
* Units: metres and radians inside the code; pixels for image quantities; degrees only in rboxes and
  at file-format edges (COCO/DOTA/YOLO-OBB files, CLI flags).
* Frames: a transform ``T_a_b`` (4x4) maps points in frame b to frame a: ``p_a = T_a_b @ p_b``.
  Camera frame is OpenCV's: +x right, +y down, +z forward (optical axis). The mesh/object frame has
  +z up along the primitive's axis, origin at the centre of the base. World: +z up, table at z = 0.
* Pixels: OpenCV's convention, the centre of the top-left pixel is (0, 0); ``u`` grows right (+x),
  ``v`` grows down (+y). Intrinsics ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` map camera points
  to these pixel coordinates. (OpenGL rasterises pixel centres at +0.5: the renderer compensates.)
* Rotated box ``rbox = [cx, cy, w, h, angle]``: centre and size in pixels, ``w >= h``, ``angle`` in
  degrees in [-90, 90), measured from the +x image axis toward +y (clockwise on screen) -- the sense
  in which ``cv2.ellipse`` and ``cv2.boxPoints`` draw. An ellipse's rbox holds its full axis lengths
  (the ellipse is inscribed in its rbox); ``angle`` is the direction of the major axis.
* Angle symmetry: a rectangle's angle has period 180 deg, a square's 90 deg, a circle's any.
* Conic: a symmetric 3x3 ``C`` with ``x^T C x = 0`` for homogeneous pixel points ``x = (u, v, 1)``.
  Conics this package returns have unit Frobenius norm and ``x^T C x < 0`` inside the ellipse.
* Maps of pixels: a 2x3 affine or 3x3 homography ``A`` acts as ``new = A @ (u, v, 1)``.
* IoU and NMS: IoU of rectangles is exact; of ellipses, exact up to rounding (see ``iou_torch``).
  NMS drops a box whose IoU with a kept, higher-scoring box is strictly above the threshold.
  (``fast_nms``, for Ultralytics' models, on ``probiou_matrix``: with any higher-scoring box.)
  ProbIoU (``probiou_matrix``, ``probiou_pairwise``) compares the boxes' Gaussians, not their overlap.
"""

from synthgen.geometry.affine import (
    affine_flip_lr,
    affine_points,
    affine_similarity,
    as_homogeneous,
)
from synthgen.geometry.angles import angle_diff_deg, angle_period
from synthgen.geometry.distance import segment_distances
from synthgen.geometry.ellipse import (
    conic_to_ellipse,
    ellipse_to_conic,
    ellipse_to_polygon,
    normalize_conic,
    transform_conic,
)
from synthgen.geometry.iou import clip_polygon, convex_overlap, ellipse_iou, polygon_iou, rbox_iou
from synthgen.geometry.projection import (
    circle_frame,
    deproject_points,
    pixel_rays,
    plane_homography,
    project_circle,
    project_points,
    project_sphere,
    ray_plane_points,
)
from synthgen.geometry.rbox import (
    median_rbox,
    min_area_rbox,
    normalize_rbox,
    polygon_area,
    polygon_to_rbox,
    rbox_axes,
    rbox_to_polygon,
    transform_rbox,
    wrap_angle_deg,
)

# The torch half (vectorised IoU and NMS) loads on first use, so numpy-only callers such as the
# render workers do not pay for importing torch.
_TORCH_NAMES = ("rbox_iou_matrix", "rbox_iou_pairwise", "ellipse_iou_matrix", "ellipse_iou_pairwise", "shape_iou_matrix",
                "rotated_nms", "overlapped_above", "probiou_matrix", "probiou_pairwise", "fast_nms")


def __getattr__(name):
    if name in _TORCH_NAMES:
        from synthgen.geometry import iou_torch

        return getattr(iou_torch, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "affine_flip_lr",
    "affine_points",
    "affine_similarity",
    "angle_diff_deg",
    "angle_period",
    "as_homogeneous",
    "circle_frame",
    "clip_polygon",
    "convex_overlap",
    "conic_to_ellipse",
    "ellipse_iou",
    "ellipse_to_conic",
    "ellipse_to_polygon",
    "median_rbox",
    "min_area_rbox",
    "normalize_conic",
    "normalize_rbox",
    "plane_homography",
    "polygon_area",
    "polygon_iou",
    "polygon_to_rbox",
    "project_circle",
    "deproject_points",
    "pixel_rays",
    "project_points",
    "ray_plane_points",
    "project_sphere",
    "rbox_axes",
    "rbox_iou",
    "rbox_to_polygon",
    "segment_distances",
    "transform_conic",
    "transform_rbox",
    "wrap_angle_deg",
    *_TORCH_NAMES,
]
