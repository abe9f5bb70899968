"""The simulated work cell: a pybullet DIRECT world with a table, the UR5 with its gripper, objects and a camera.

World frame: +z up, the table top is the plane z = 0, the robot's base frame is the world frame (the arm
stands on the table at the origin) and the objects lie in front of it (+x). Library objects enter the
world with a collision shape made once and cached: the convex hull of the mesh, or a V-HACD convex
decomposition where the mesh is markedly concave (a cup); their mass is the primitive's volume times a
density, their centre of mass the primitive's centroid. Poses cross this module's boundary as
``T_world_obj`` of the canonical mesh frame (:class:`synthgen.scene.ObjectPose`), whatever pybullet
does with inertial frames inside.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh

from grasp import ik, ur5
from grasp.camera import CellLighting, RGBD, look_at, render, zed_camera
from grasp.gripper import Gripper
from synthgen import atomic
from synthgen.bullet import c_output_silenced, connect, is_concave, quat_xyzw, simplified_hull
from synthgen.meshes.primitive import Primitive
from synthgen.scene import Appearance, Camera, ObjectPose

DENSITY = 400.0          # kg/m^3: packaged household goods, between a cereal box and a full can
OBJECT_FRICTION = 0.8
TABLE_FRICTION = 0.6
TABLE_SIZE = (2.0, 1.6, 0.04)
TABLE_CENTRE_XY = (0.5, 0.0)
MAT_SIZE = (0.9, 1.2)     # m (x, y): the textured table top around the work area (see Cell.set_table_texture)
MAT_THICKNESS = 0.001     # m: visual only; objects stand on the table 1 mm below its top
#: The arm's rest and handover posture (the human's hand): TCP at (0.30, -0.45, 0.35) pointing down,
#: beside the work area and out of the camera's view of it.
HOME_Q = np.array([1.956, -1.457, 1.288, -1.402, -1.571, 1.956])


def cache_dir() -> Path:
    """Where prepared meshes and the URDF are kept between runs (``$SYNTHGEN_CACHE/grasp``, default .cache)."""
    return Path(os.environ.get("SYNTHGEN_CACHE", ".cache")) / "grasp"


def default_camera() -> Camera:
    """The cell's top camera: a ZED (VGA) 0.55 m from the work area's centre, 21 deg off vertical, robot at top.

    At this distance a 66 mm can spans about 45 px of the 672 px image, 7 % of its width -- inside the
    range of the training renders (0.4-1.2 m with a 600 px focal length over 640 px: 5-15 %).
    """
    return zed_camera(look_at(eye_world=(0.70, 0.0, 0.51), target_world=(0.50, 0.0, 0.0),
                              up_world=(-1.0, 0.0, 0.0)))


# --------------------------------------------------------------------------------------------------
# Objects


@dataclass(frozen=True)
class SimObject:
    """A library object prepared for simulation: render mesh, collision mesh and mass."""

    name: str
    primitive: Primitive
    visual_file: Path        # textured OBJ in the canonical mesh frame
    collision_file: Path     # OBJ: one convex hull, or the convex pieces of a decomposition
    convex_pieces: int
    mass: float

    @property
    def kind(self) -> str:
        return self.primitive.kind

    @property
    def centroid_obj(self) -> np.ndarray:
        """The primitive's centroid (the centre of mass) in the mesh frame."""
        return np.array([0.0, 0.0, self.primitive.size_m[2] / 2.0])


def primitive_volume(primitive: Primitive) -> float:
    d = primitive.dimensions
    if primitive.kind == "cylinder":
        return float(np.pi * d["radius"] ** 2 * d["height"])
    if primitive.kind == "box":
        return float(np.prod(d["extents"]))
    return float(4.0 / 3.0 * np.pi * d["radius"] ** 3)


def _textured(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh with a texture pybullet can read: vertex/face colours baked into a small texture."""
    mesh = mesh.copy()
    if isinstance(mesh.visual, trimesh.visual.ColorVisuals) and mesh.visual.kind is not None:
        mesh.visual = mesh.visual.to_texture()
    return mesh


def prepare_object(name: str, primitive: Primitive | None, mesh: trimesh.Trimesh, density: float = DENSITY,
                   root: Path | None = None, decompose: bool = True) -> SimObject:
    """Write (once, cached by content) the render and collision meshes of an object; return its record.

    ``primitive`` None: a distractor, whose mass comes from its convex hull's volume. ``decompose=False``
    keeps the convex hull even for a concave mesh.
    """
    root = cache_dir() if root is None else Path(root)
    digest = hashlib.sha1(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes()
                          + np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes()).hexdigest()[:12]
    folder = root / "objects" / f"{name}-{digest}"
    if not (folder / "collision.obj").is_file():
        with atomic.atomic_dir(folder) as tmp:
            _textured(mesh).export(tmp / "visual.obj")
            hull = mesh.convex_hull
            if decompose and is_concave(mesh, hull):
                trimesh.Trimesh(mesh.vertices, mesh.faces).export(tmp / "source.obj")
                client = connect()
                with c_output_silenced():  # V-HACD prints its progress from C
                    client.vhacd(str(tmp / "source.obj"), str(tmp / "collision.obj"), str(tmp / "vhacd.log"),
                                 resolution=200000, maxNumVerticesPerCH=48)
                client.disconnect()
            else:
                simplified_hull(hull).export(tmp / "collision.obj")
    text = (folder / "collision.obj").read_text()
    pieces = max(1, sum(1 for line in text.splitlines() if line.startswith("o ")))
    volume = primitive_volume(primitive) if primitive is not None else float(mesh.convex_hull.volume)
    return SimObject(name, primitive, folder / "visual.obj", folder / "collision.obj", pieces, mass=density * volume)


def primitive_object(name: str, kind: str, size: tuple[float, ...], rgb=(180, 60, 50),
                     density: float = DENSITY) -> SimObject:
    """An object that *is* its primitive (a trimesh cylinder ``(r, h)`` or box ``(x, y, z)``), coloured.

    For tests and benchmarks that must not depend on a mesh library.
    """
    from synthgen.meshes.primitive import Primitive, labelled_faces

    if kind == "cylinder":
        r, h = size
        dims = {"radius": float(r), "height": float(h)}
        mesh = trimesh.creation.cylinder(radius=r, height=h, sections=48)
        height = h
    elif kind == "box":
        dims = {"extents": [float(v) for v in size]}
        mesh = trimesh.creation.box(extents=size)
        height = size[2]
    else:
        raise ValueError(f"primitive_object makes cylinders and boxes, not {kind!r}")
    mesh.apply_translation([0.0, 0.0, height / 2])  # origin at the centre of the base
    mesh.visual.vertex_colors = [*rgb, 255]
    poses = [{"T_rest_mesh": np.eye(4).tolist(), "probability": 1.0}]
    return prepare_object(name, Primitive(name, kind, dims, labelled_faces(kind, dims), poses, 0.0, 1.0),
                          mesh, density)


def library_objects(library: Path, density: float = DENSITY) -> list[SimObject]:
    """Every cylinder and box of the mesh library at ``library``, prepared for simulation."""
    from synthgen.meshes.library import load_library

    return [prepare_object(e.name, e.primitive, e.load_mesh(), density)
            for e in load_library(library) if e.primitive.kind in ("cylinder", "box")]


def top_face(primitive: Primitive, T_world_obj: np.ndarray) -> dict | None:
    """The labelled face of ``primitive`` that points up in the world (normal within 25 deg of +z)."""
    best, best_up = None, np.cos(np.radians(25.0))
    for face in primitive.faces:
        if face["shape"] == "sphere":
            continue
        up = float((T_world_obj[:3, :3] @ np.asarray(face["normal"], float))[2])
        if up > best_up:
            best, best_up = face, up
    return best


def face_extent(face: dict) -> tuple[float, float]:
    """(longer, shorter) side of a labelled face in metres (a circle: its diameter twice)."""
    if face["shape"] == "circle":
        return 2 * face["radius"], 2 * face["radius"]
    a, b = (2 * float(np.linalg.norm(e)) for e in face["half_edges"])
    return max(a, b), min(a, b)


# --------------------------------------------------------------------------------------------------
# The world


@dataclass
class Placed:
    """An object in the world: its pybullet body and whether its surface is glossy (depth holes)."""

    uid: int
    obj: SimObject
    glossy: bool = False


@dataclass
class Cell:
    """The pybullet world: table, UR5 with gripper, camera, placed objects. One DIRECT client each."""

    gripper: Gripper = field(default_factory=Gripper)
    camera: Camera = field(default_factory=default_camera)
    lighting: CellLighting = field(default_factory=CellLighting)
    table_texture_bgr: np.ndarray | None = None
    time_step: float = 1.0 / 240.0

    def __post_init__(self):
        self.client = connect()
        self.placed: dict[int, Placed] = {}
        self.steps = 0  # simulation steps taken since the cell was made
        self.redrawn_piles = 0  # settled clutter layouts the last populate drew again (grasp.clutter)
        self.events: list = []  # (step, order, callable) run by step() when due
        self.reset()

    # -- building
    def reset(self) -> None:
        """An empty world: table and the arm at its home posture."""
        c = self.client
        c.resetSimulation()
        c.setGravity(0, 0, -9.81)
        c.setPhysicsEngineParameter(fixedTimeStep=self.time_step, numSolverIterations=50,
                                    deterministicOverlappingPairs=1)
        half = np.array(TABLE_SIZE) / 2
        centre = [TABLE_CENTRE_XY[0], TABLE_CENTRE_XY[1], -half[2]]
        self.table = c.createMultiBody(
            0, c.createCollisionShape(c.GEOM_BOX, halfExtents=half.tolist()),
            c.createVisualShape(c.GEOM_BOX, halfExtents=half.tolist(), rgbaColor=[0.62, 0.50, 0.38, 1]), centre)
        c.changeDynamics(self.table, -1, lateralFriction=TABLE_FRICTION)
        self.mat = None
        if self.table_texture_bgr is not None:
            self.set_table_texture(self.table_texture_bgr)
        self.robot = c.loadURDF(str(self._urdf_file()), useFixedBase=True,
                                flags=c.URDF_USE_INERTIA_FROM_FILE)
        self.joint = {c.getJointInfo(self.robot, j)[1].decode(): j for j in range(c.getNumJoints(self.robot))}
        self.link = {c.getJointInfo(self.robot, j)[12].decode(): j for j in range(c.getNumJoints(self.robot))}
        self.arm_joints = [self.joint[n] for n in ur5.JOINT_NAMES]
        self.finger_joints = [self.joint["finger_left"], self.joint["finger_right"]]
        self.finger_links = {self.link["finger_left"], self.link["finger_right"]}
        self.gripper_links = self.finger_links | {self.link["gripper_palm"]}
        for j in self.finger_links:
            c.changeDynamics(self.robot, j, lateralFriction=self.gripper.pad_friction, spinningFriction=0.002)
        # The fingers are geared together (as the real linkage is): they close symmetrically about the TCP.
        gear = c.createConstraint(self.robot, self.finger_joints[0], self.robot, self.finger_joints[1],
                                  jointType=c.JOINT_GEAR, jointAxis=[0, 1, 0], parentFramePosition=[0, 0, 0],
                                  childFramePosition=[0, 0, 0])
        c.changeConstraint(gear, gearRatio=-1, erp=0.2, maxForce=4 * self.gripper.grip_force)
        # The base and shoulder stand on the table; they are not "colliding" with it.
        for link in (-1, self.link["link1"]):
            c.setCollisionFilterPair(self.robot, self.table, link, -1, 0)
        self.placed = {}
        self.distractors: dict[int, object] = {}
        self.events = []
        self.set_arm(HOME_Q)
        self.set_gripper(self.gripper.stroke)

    def _urdf_file(self) -> Path:
        text = ur5.urdf(self.gripper.urdf_fragment())
        path = cache_dir() / f"ur5-{hashlib.sha1(text.encode()).hexdigest()[:12]}.urdf"
        if not path.is_file():
            atomic.write_text(path, text)
        return path

    def set_table_texture(self, texture_bgr: np.ndarray) -> None:
        """Cover the work area with an image (BGR uint8): a visual-only mat of ``MAT_SIZE`` on the table top.

        Why a mat and not the whole 2 x 1.6 m top: the camera sees about 1 x 0.6 m, so a photo spread
        over the table would be seen at a quarter of its resolution; on the mat it is about the camera's.
        """
        digest = hashlib.sha1(np.ascontiguousarray(texture_bgr).tobytes()).hexdigest()[:12]
        path = cache_dir() / "textures" / f"table-{digest}.png"
        if not path.is_file():
            ok, png = cv2.imencode(".png", texture_bgr)
            atomic.write_bytes(path, png.tobytes())
        c = self.client
        if self.mat is None:
            half = [MAT_SIZE[0] / 2, MAT_SIZE[1] / 2, MAT_THICKNESS / 2]
            self.mat = c.createMultiBody(0, -1, c.createVisualShape(c.GEOM_BOX, halfExtents=half),
                                         [TABLE_CENTRE_XY[0], TABLE_CENTRE_XY[1], MAT_THICKNESS / 2])
        c.changeVisualShape(self.mat, -1, textureUniqueId=c.loadTexture(str(path)), rgbaColor=[1, 1, 1, 1])

    def add_object(self, obj: SimObject, T_world_obj: np.ndarray, glossy: bool = False) -> int:
        """Put ``obj`` at ``T_world_obj`` (its mesh frame in the world); return its body id."""
        c = self.client
        col = c.createCollisionShape(c.GEOM_MESH, fileName=str(obj.collision_file))
        vis = c.createVisualShape(c.GEOM_MESH, fileName=str(obj.visual_file))
        quat = quat_xyzw(T_world_obj[:3, :3])
        uid = c.createMultiBody(obj.mass, col, vis, T_world_obj[:3, 3].tolist(), quat,
                                baseInertialFramePosition=obj.centroid_obj.tolist())
        c.changeDynamics(uid, -1, lateralFriction=OBJECT_FRICTION, spinningFriction=0.002,
                         rollingFriction=0.0002, restitution=0.0)
        self.placed[uid] = Placed(uid, obj, glossy)
        return uid

    def add_distractor(self, distractor, T_world_obj: np.ndarray, rgba) -> int:
        """Put a distractor (:class:`grasp.scenery.Distractor`) at ``T_world_obj`` in colour ``rgba``; its body id."""
        c = self.client
        col = c.createCollisionShape(c.GEOM_MESH, fileName=str(distractor.collision_file))
        vis = c.createVisualShape(c.GEOM_MESH, fileName=str(distractor.visual_file), rgbaColor=list(rgba))
        uid = c.createMultiBody(distractor.mass, col, vis, T_world_obj[:3, 3].tolist(), quat_xyzw(T_world_obj[:3, :3]),
                                baseInertialFramePosition=list(distractor.centroid))
        # a ball on a table-cloth rolls a few centimetres, not across the table
        c.changeDynamics(uid, -1, lateralFriction=OBJECT_FRICTION, spinningFriction=0.005, rollingFriction=0.01)
        self.distractors[uid] = distractor
        return uid

    def clear_objects(self) -> None:
        """Take every object and distractor off the table (the arm and the table stay)."""
        for uid in list(self.placed) + list(self.distractors):
            self.client.removeBody(uid)
        self.placed, self.distractors = {}, {}

    def remove_object(self, uid: int) -> None:
        self.client.removeBody(uid)
        del self.placed[uid]

    # -- state
    def object_pose(self, uid: int) -> np.ndarray:
        """``T_world_obj`` of a placed object (pybullet reports its centre-of-mass frame)."""
        pos, quat = self.client.getBasePositionAndOrientation(uid)
        T = np.eye(4)
        T[:3, :3] = np.array(self.client.getMatrixFromQuaternion(quat)).reshape(3, 3)
        T[:3, 3] = np.asarray(pos) - T[:3, :3] @ self.placed[uid].obj.centroid_obj
        return T

    def object_poses(self) -> tuple[ObjectPose, ...]:
        """The scene record of what is where (gloss 1 marks a glossy object)."""
        return tuple(ObjectPose(p.obj.name, self.object_pose(uid), Appearance(gloss=1.0 if p.glossy else None))
                     for uid, p in sorted(self.placed.items()))

    def arm_q(self) -> np.ndarray:
        return np.array([s[0] for s in self.client.getJointStates(self.robot, self.arm_joints)])

    def finger_opening(self) -> float:
        return float(sum(s[0] for s in self.client.getJointStates(self.robot, self.finger_joints)))

    def link_pose(self, link: str) -> np.ndarray:
        state = self.client.getLinkState(self.robot, self.link[link], computeForwardKinematics=True)
        T = np.eye(4)
        T[:3, :3] = np.array(self.client.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        T[:3, 3] = state[4]
        return T

    def tcp_pose(self) -> np.ndarray:
        """``T_world_tcp`` as simulated."""
        return self.link_pose("tcp")

    # -- commanding
    def set_arm(self, q: np.ndarray) -> None:
        """Teleport the arm to ``q`` (at rest) and hold it there."""
        for j, qi in zip(self.arm_joints, q):
            self.client.resetJointState(self.robot, j, float(qi), 0.0)
        self.command_arm(q, np.zeros(6))

    def command_arm(self, q: np.ndarray, qd: np.ndarray) -> None:
        self.client.setJointMotorControlArray(
            self.robot, self.arm_joints, self.client.POSITION_CONTROL, targetPositions=list(map(float, q)),
            targetVelocities=list(map(float, qd)), forces=ur5.TORQUE_LIMIT.tolist(),
            positionGains=[0.6] * 6, velocityGains=[1.0] * 6)

    def set_gripper(self, opening: float) -> None:
        """Teleport the fingers to a pad-to-pad ``opening`` and hold it."""
        s = self.gripper.finger_position(opening)
        for j in self.finger_joints:
            self.client.resetJointState(self.robot, j, s, 0.0)
        self.command_gripper(opening)

    def command_gripper(self, opening: float) -> None:
        s = self.gripper.finger_position(opening)
        for j in self.finger_joints:
            self.client.setJointMotorControl2(self.robot, j, self.client.POSITION_CONTROL, targetPosition=s,
                                              force=self.gripper.grip_force, maxVelocity=self.gripper.finger_speed)

    def step(self, n: int = 1) -> None:
        """Advance the simulation ``n`` steps, running the events that fall due on the way (:meth:`at`)."""
        for _ in range(n):
            self.client.stepSimulation()
            self.steps += 1
            while self.events and self.events[0][0] <= self.steps:
                self.events.pop(0)[2](self)

    def at(self, time_s: float, event) -> None:
        """Run ``event(cell)`` once the simulation clock (``steps * time_step``) reaches ``time_s``, whatever
        the robot is doing then -- a person putting an object down beside it."""
        step = int(round(time_s / self.time_step))
        self.events.append((step, len(self.events), event))
        self.events.sort(key=lambda e: e[:2])

    @property
    def sim_time(self) -> float:
        return self.steps * self.time_step

    def settle(self, seconds: float = 0.3) -> None:
        self.step(int(round(seconds / self.time_step)))

    def robot_contacts(self) -> list[tuple[int, int]]:
        """(robot link, other body) of every contact of the arm or gripper now."""
        return [(pt[3], pt[2]) for pt in self.client.getContactPoints(bodyA=self.robot)]

    def contacts_of(self, uid: int) -> set[int]:
        """The bodies touching body ``uid`` now."""
        return {pt[2] for pt in self.client.getContactPoints(bodyA=uid)}

    def link_name(self, link: int) -> str:
        return "base_link" if link == -1 else self.client.getJointInfo(self.robot, link)[12].decode()

    # -- kinematics of this cell
    def solve_ik(self, T_world_tcp: np.ndarray, q_ref: np.ndarray) -> np.ndarray | None:
        """Joint angles putting the TCP at ``T_world_tcp`` (world = robot base frame), nearest ``q_ref``."""
        T_base_flange = T_world_tcp @ np.linalg.inv(self.gripper.T_flange_tcp)
        return ik.solve(T_base_flange, q_ref)

    def tcp_fk(self, q: np.ndarray) -> np.ndarray:
        return ur5.forward_kinematics(q) @ self.gripper.T_flange_tcp

    # -- sensing
    def capture(self, camera: Camera | None = None) -> RGBD:
        return render(self.client, self.camera if camera is None else camera, self.lighting)

    def close(self) -> None:
        self.client.disconnect()


def top_down_tcp(centre_world: np.ndarray, closing_yaw: float) -> np.ndarray:
    """``T_world_tcp`` pointing straight down at ``centre_world``, fingers closing along ``closing_yaw``.

    The TCP's z (approach) is world -z and its y (closing axis) is ``(cos yaw, sin yaw, 0)``.
    """
    c, s = np.cos(closing_yaw), np.sin(closing_yaw)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = (-s, c, 0.0), (c, s, 0.0), (0.0, 0.0, -1.0)
    T[:3, 3] = centre_world
    return T
