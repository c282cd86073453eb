"""The pybullet world: table, Franka Panda, blocks and mugs, arm control, state and rendering.

Frames follow LDIP: the robot base sits at world (0, 0, 0.42) with identity rotation; the
flange is `panda_link8`; the grip point is 0.11 m below the flange. The robot API expresses the
flange orientation *relative to pointing down*: the identity quaternion means "pointing down,
fingers closing along world y", and a pure-yaw quaternion (as `get_obj_pose` returns) turns
the hand about the vertical. So `move(pos, obj_quat)` aligns the fingers with a block's faces.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pybullet as pb
import pybullet_data
from triplebus.policy.api import OBJ_POSE_Z_OFFSET
from triplebus.schemas import CameraInfo, ObjectPose, WorldState
from triplebus.services.sim._errors import UnreachableError
from triplebus.services.sim._scene import ObjectSpec, SceneSpec

__all__ = ["GRIP_OFFSET", "OBJ_POSE_Z_OFFSET", "SimWorld", "camera_info"]

FloatArray = npt.NDArray[np.float64]
Vec = Sequence[float] | FloatArray

GRIP_OFFSET = 0.11
"""Grip point distance below the flange (m)."""

DT = 1.0 / 240.0
_ARM = list(range(7))
_FLANGE_LINK = 7
_FINGERS = (9, 10)
_ARM_FORCES = [87.0] * 4 + [12.0] * 3
_ARM_MAX_VEL = 1.6  # rad/s: fast, yet a friction grasp on a 10 g block survives the jerk
_FINGER_FORCE = 20.0
# Per finger. A 6 cm gap clears a 4 cm block (the hand is yaw-aligned with it) and sweeps
# less of the neighbourhood than the full 8 cm: measured on LDIP1_v1, 71.0 % of re-grounded
# goals match the published ones vs 69.2 % at 0.04 (0.025 is worse: 59 %, it drags blocks).
_FINGER_OPEN = 0.03
_REST_POSE = [0.0, -0.3, 0.0, -2.3, 0.0, 2.0, 0.0]
_WAYPOINT_STEP = 0.06  # m between Cartesian waypoints
_CAP_STEPS_WAYPOINT = 120
_CAP_STEPS_FINAL = 480
_CAP_STEPS_GRIPPER = 240
_REACH_TOLERANCE = 0.02
_TABLE_PENETRATION = 0.02


def _qmul(a: Vec, b: Vec) -> FloatArray:
    """Hamilton product of two quaternions in pybullet's [x, y, z, w] order."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def _qinv(q: Vec) -> FloatArray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def _yaw_of(q_xyzw: Vec) -> float:
    x, y, z, w = q_xyzw
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _yaw_quat(yaw: float) -> FloatArray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def _slerp(a: FloatArray, b: FloatArray, t: float) -> FloatArray:
    d = float(np.dot(a, b))
    if d < 0.0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + t * (b - a)
        return q / float(np.linalg.norm(q))
    theta = math.acos(d)
    q = (math.sin((1 - t) * theta) * a + math.sin(t * theta) * b) / math.sin(theta)
    return q / float(np.linalg.norm(q))


# Flange orientation meaning "pointing down" (API identity): hand = Rx(pi), flange = hand Rz(-45°)
# because panda_hand is mounted 45° about z on panda_link8.
_Q_DOWN = _qmul([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, math.sin(-math.pi / 8), math.cos(-math.pi / 8)])


def api_to_flange_quat(q_wxyz: Vec) -> FloatArray:
    """API quaternion [w, x, y, z] (relative to pointing down) -> flange world [x, y, z, w]."""
    w, x, y, z = q_wxyz
    return _qmul([x, y, z, w], _Q_DOWN)


def flange_to_api_quat(q_xyzw: Vec) -> FloatArray:
    """Flange world [x, y, z, w] -> API quaternion [w, x, y, z]."""
    x, y, z, w = _qmul(q_xyzw, _qinv(_Q_DOWN))
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def camera_info(width: int = 640, height: int = 480) -> CameraInfo:
    """The fixed, calibrated camera above the table (OpenCV frame: x right, y down, z forward).

    It looks almost straight down at the table centre from 0.83 m, image up = world +x (away
    from the robot), so block top faces (square, triangle, circle, hexagon) are visible.
    """
    eye, target, up = _camera_pose()
    view = np.array(pb.computeViewMatrix(eye, target, up)).reshape(4, 4).T  # column-major in
    fov = math.radians(_FOV_DEG)
    f = (height / 2) / math.tan(fov / 2)
    world_from_gl = np.linalg.inv(view)
    world_from_cv = world_from_gl @ np.diag([1.0, -1.0, -1.0, 1.0])
    return CameraInfo(
        width=width,
        height=height,
        fx=f,
        fy=f,
        cx=width / 2,
        cy=height / 2,
        world_from_camera=[float(v) for v in world_from_cv.reshape(-1)],
        near=_NEAR,
        far=_FAR,
    )


_FOV_DEG = 45.0
_NEAR, _FAR = 0.01, 5.0


def _camera_pose() -> tuple[list[float], list[float], list[float]]:
    return [0.62, 0.0, 1.25], [0.56, 0.0, 0.421], [1.0, 0.0, 0.0]


def _prism_mesh(
    polygon: list[tuple[float, float]], height: float
) -> tuple[list[list[float]], list[int], list[list[float]]]:
    """Flat-shaded prism over a convex CCW polygon: vertices, triangle indices, normals."""
    h = height / 2
    verts: list[list[float]] = []
    norms: list[list[float]] = []
    idx: list[int] = []

    def face(points: list[list[float]], normal: list[float]) -> None:
        base = len(verts)
        verts.extend(points)
        norms.extend([normal] * len(points))
        for i in range(1, len(points) - 1):
            idx.extend([base, base + i, base + i + 1])

    face([[x, y, h] for x, y in polygon], [0.0, 0.0, 1.0])
    face([[x, y, -h] for x, y in reversed(polygon)], [0.0, 0.0, -1.0])
    n = len(polygon)
    for i in range(n):
        (x0, y0), (x1, y1) = polygon[i], polygon[(i + 1) % n]
        nx, ny = y1 - y0, -(x1 - x0)
        length = math.hypot(nx, ny)
        face(
            [[x0, y0, -h], [x1, y1, -h], [x1, y1, h], [x0, y0, h]],
            [nx / length, ny / length, 0.0],
        )
    return verts, idx, norms


class SimWorld:
    """One pybullet DIRECT client holding one scene; reset by restoring a saved state.

    Args:
        spec: the scene to build.
    """

    def __init__(self, spec: SceneSpec) -> None:
        self.base_spec = spec
        self.spec = spec
        self.cid = pb.connect(pb.DIRECT)
        self._ghost = pb.connect(pb.DIRECT)  # kinematic twin for IK/FK without disturbing physics
        self.base = np.array(spec.robot_base, dtype=float)
        self.steps = 0
        self.gripper_state: str = "initial"
        self.bodies: dict[str, int] = {}
        self._finger_target = _FINGER_OPEN
        self._build()

    # --- construction ----------------------------------------------------------------------

    def _build(self) -> None:
        c = self.cid
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self._ghost)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(DT, physicsClientId=c)
        # Solver warm-start impulses are not part of a saved state; without warm starting a
        # reset does not depend on what the previous program did.
        pb.setPhysicsEngineParameter(
            warmStartingFactor=0.0, deterministicOverlappingPairs=1, physicsClientId=c
        )
        spec = self.spec
        plane = pb.loadURDF("plane.urdf", physicsClientId=c)
        pb.changeVisualShape(plane, -1, rgbaColor=[0.55, 0.55, 0.58, 1], physicsClientId=c)
        half = [0.45, 0.6, 0.2105]
        table_col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        table_vis = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.72, 0.58, 0.42, 1], physicsClientId=c
        )
        self.table = pb.createMultiBody(
            0, table_col, table_vis, [0.6, 0.0, spec.table_top_z - half[2]], physicsClientId=c
        )
        pb.changeDynamics(self.table, -1, lateralFriction=0.8, physicsClientId=c)
        flags = pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        self.robot = pb.loadURDF(
            "franka_panda/panda.urdf", spec.robot_base, useFixedBase=True, flags=flags,
            physicsClientId=c,
        )  # fmt: skip
        self.ghost = pb.loadURDF(
            "franka_panda/panda.urdf", spec.robot_base, useFixedBase=True,
            physicsClientId=self._ghost,
        )  # fmt: skip
        for link in _FINGERS:
            pb.changeDynamics(
                self.robot, link, lateralFriction=2.0, spinningFriction=0.01,
                frictionAnchor=True, physicsClientId=c,
            )  # fmt: skip
        self._gear = self._make_gear()
        info = [pb.getJointInfo(self.robot, j, physicsClientId=c) for j in _ARM]
        self._lower = [i[8] for i in info] + [0.0, 0.0]
        self._upper = [i[9] for i in info] + [_FINGER_OPEN, _FINGER_OPEN]
        self._ranges = [u - lo for lo, u in zip(self._lower, self._upper, strict=True)]
        for o in spec.objects:
            self.bodies[o.name] = self._make_object(o)
        home_world = self.base + np.array(spec.home_flange)
        q, residual = self._ik(home_world, api_to_flange_quat([1, 0, 0, 0]), _REST_POSE)
        if residual > 1e-3:  # pragma: no cover - a property of the URDF and the scene file
            raise RuntimeError(f"home pose unreachable (residual {residual:.4f} m)")
        self.home_q = q
        for j, v in zip(_ARM, q, strict=True):
            pb.resetJointState(self.robot, j, v, physicsClientId=c)
        for j in _FINGERS:
            pb.resetJointState(self.robot, j, _FINGER_OPEN, physicsClientId=c)
        self._hold_targets()
        for _ in range(60):  # settle blocks onto the table so a reset starts at rest
            pb.stepSimulation(physicsClientId=c)
        self._state = pb.saveState(physicsClientId=c)
        self._ghost_state = pb.saveState(physicsClientId=self._ghost)
        self.steps = 0

    def _make_gear(self) -> int:
        # Gear the fingers together (ratio -1): two independent force-limited fingers squeezing
        # a block can drift as a pair, sliding the block off-centre.
        gear = pb.createConstraint(
            self.robot, _FINGERS[0], self.robot, _FINGERS[1], jointType=pb.JOINT_GEAR,
            jointAxis=[1, 0, 0], parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 0],
            physicsClientId=self.cid,
        )  # fmt: skip
        pb.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=self.cid)
        return int(gear)

    def _make_object(self, o: ObjectSpec) -> int:
        c = self.cid
        orn = _yaw_quat(o.yaw)
        if o.kind == "mug":
            body = pb.loadURDF(
                "objects/mug.urdf", [o.position[0], o.position[1], o.position[2] + 0.003],
                orn, useFixedBase=True, physicsClientId=c,
            )  # fmt: skip
            # Mugs are visual only: a dropped block passes through and lands on the table.
            pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=c)
            pb.changeVisualShape(body, -1, rgbaColor=list(o.rgba), physicsClientId=c)
            return int(body)
        half = [s / 2 for s in o.size]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        r = half[0]
        if o.visual == "cylinder":
            vis = pb.createVisualShape(
                pb.GEOM_CYLINDER, radius=r, length=o.size[2], rgbaColor=list(o.rgba),
                physicsClientId=c,
            )  # fmt: skip
        elif o.visual in ("triangular_prism", "hexagonal_prism"):
            n = 3 if o.visual == "triangular_prism" else 6
            poly = [
                (r * math.cos(math.pi / 2 + 2 * math.pi * k / n),
                 r * math.sin(math.pi / 2 + 2 * math.pi * k / n))
                for k in range(n)
            ]  # fmt: skip
            verts, idx, norms = _prism_mesh(poly, o.size[2])
            vis = pb.createVisualShape(
                pb.GEOM_MESH, vertices=verts, indices=idx, normals=norms,
                rgbaColor=list(o.rgba), physicsClientId=c,
            )  # fmt: skip
        else:
            vis = pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=half, rgbaColor=list(o.rgba), physicsClientId=c
            )
        mass = 0.0 if o.fixed else o.mass  # mass 0 = static: the "welded" block
        body = pb.createMultiBody(mass, col, vis, list(o.position), orn, physicsClientId=c)
        pb.changeDynamics(
            body, -1, lateralFriction=1.0, spinningFriction=0.005, rollingFriction=0.0,
            # Sleeping state is not part of a saved state: never sleep, so resets are exact.
            activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=c,
        )  # fmt: skip
        return int(body)

    # --- reset / state -------------------------------------------------------------------

    def reset(self, layout_seed: int | None = None) -> None:
        """Restore the initial state (or a randomized layout), gripper state "initial"."""
        c = self.cid
        # restoreState only refills contact manifolds that exist at that moment, so the result
        # would depend on the previous program. Drop every manifold first (move the blocks
        # apart and run collision detection): each reset then starts from fresh contacts.
        for k, o in enumerate(self.base_spec.blocks):
            pb.resetBasePositionAndOrientation(
                self.bodies[o.name], [0.0, 0.0, 50.0 + k], [0, 0, 0, 1], physicsClientId=c
            )
        pb.performCollisionDetection(physicsClientId=c)
        pb.restoreState(self._state, physicsClientId=c)
        pb.restoreState(self._ghost_state, physicsClientId=self._ghost)
        # A constraint's warm-start impulse is not part of a saved state: recreate the gear so
        # a reset does not depend on what the previous program did.
        pb.removeConstraint(self._gear, physicsClientId=c)
        self._gear = self._make_gear()
        spec = self.base_spec
        self.spec = spec if layout_seed is None else spec.randomized(layout_seed)
        if layout_seed is not None:
            for o in self.spec.objects:
                z = o.position[2] + (0.003 if o.kind == "mug" else 0.0)
                pb.resetBasePositionAndOrientation(
                    self.bodies[o.name], [o.position[0], o.position[1], z], _yaw_quat(o.yaw),
                    physicsClientId=c,
                )  # fmt: skip
        self._hold_targets()
        self._finger_target = _FINGER_OPEN
        self.gripper_state = "initial"
        self.steps = 0

    def close(self) -> None:
        """Disconnect both pybullet clients."""
        for cid in (self.cid, self._ghost):
            if pb.isConnected(cid):
                pb.disconnect(cid)

    @property
    def sim_time(self) -> float:
        """Simulated seconds since the last reset."""
        return self.steps * DT

    def joints(self) -> list[float]:
        return [s[0] for s in pb.getJointStates(self.robot, _ARM, physicsClientId=self.cid)]

    def flange_pose(self) -> tuple[FloatArray, FloatArray]:
        """Flange position in the base frame and API quaternion [w, x, y, z]."""
        s = pb.getLinkState(
            self.robot, _FLANGE_LINK, computeForwardKinematics=True, physicsClientId=self.cid
        )
        return np.array(s[4]) - self.base, flange_to_api_quat(s[5])

    def object_world_pose(self, name: str) -> tuple[FloatArray, float]:
        """World position and yaw of a canonical object name."""
        pos, orn = pb.getBasePositionAndOrientation(self.bodies[name], physicsClientId=self.cid)
        if self.spec.resolve(name).kind == "mug":
            pos = (pos[0], pos[1], pos[2] - 0.003)
        return np.array(pos), _yaw_of(orn)

    def world_state(self) -> WorldState:
        """The state LDIP scores: flange position (base frame), gripper state, object poses."""
        pos, _ = self.flange_pose()
        objects = {}
        for o in self.spec.objects:
            p, yaw = self.object_world_pose(o.name)
            q = _yaw_quat(yaw)
            objects[o.name] = ObjectPose(
                position=(float(p[0]), float(p[1]), float(p[2])),
                quaternion=(float(q[3]), 0.0, 0.0, float(q[2])),
            )
        state = self.gripper_state
        assert state in ("open", "close", "initial")
        return WorldState(
            gripper_pos=(float(pos[0]), float(pos[1]), float(pos[2])),
            gripper_state=state,  # type: ignore[arg-type]
            objects=objects,
        )

    # --- control -------------------------------------------------------------------------

    def _ik(
        self, pos_world: FloatArray, orn_xyzw: FloatArray, seed: Sequence[float]
    ) -> tuple[list[float], float]:
        g = self._ghost
        for j, v in zip(_ARM, seed, strict=True):
            pb.resetJointState(self.ghost, j, v, physicsClientId=g)
        q = list(seed)
        residual = float("inf")
        for attempt in range(6):
            # Null-space IK keeps the elbow up near the rest pose; it converges loosely, so
            # later rounds refine from the current solution with plain damped least squares.
            if attempt < 2:
                sol = pb.calculateInverseKinematics(
                    self.ghost, _FLANGE_LINK, list(pos_world), list(orn_xyzw),
                    lowerLimits=self._lower, upperLimits=self._upper, jointRanges=self._ranges,
                    restPoses=[*_REST_POSE, 0.0, 0.0], maxNumIterations=100,
                    residualThreshold=1e-6, physicsClientId=g,
                )  # fmt: skip
            else:
                sol = pb.calculateInverseKinematics(
                    self.ghost, _FLANGE_LINK, list(pos_world), list(orn_xyzw),
                    maxNumIterations=100, residualThreshold=1e-6, physicsClientId=g,
                )  # fmt: skip
            q = [
                min(max(v, lo), u)
                for v, lo, u in zip(sol[:7], self._lower[:7], self._upper[:7], strict=True)
            ]
            for j, v in zip(_ARM, q, strict=True):
                pb.resetJointState(self.ghost, j, v, physicsClientId=g)
            s = pb.getLinkState(
                self.ghost, _FLANGE_LINK, computeForwardKinematics=True, physicsClientId=g
            )
            residual = float(np.linalg.norm(np.array(s[4]) - pos_world))
            if residual < 2e-4:
                break
        return q, residual

    def _hold_targets(self, q: Sequence[float] | None = None) -> None:
        self._arm_target = list(self.home_q if q is None else q)
        for j, v, f in zip(_ARM, self._arm_target, _ARM_FORCES, strict=True):
            pb.setJointMotorControl2(
                self.robot, j, pb.POSITION_CONTROL, targetPosition=v, force=f,
                maxVelocity=_ARM_MAX_VEL, physicsClientId=self.cid,
            )  # fmt: skip
        for j in _FINGERS:
            pb.setJointMotorControl2(
                self.robot, j, pb.POSITION_CONTROL, targetPosition=self._finger_target,
                force=_FINGER_FORCE, physicsClientId=self.cid,
            )  # fmt: skip

    def _step(self, n: int = 1) -> None:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.cid)
        self.steps += n

    def _run_to(self, q: Sequence[float], tol: float, cap: int) -> None:
        self._hold_targets(q)
        target = np.array(q)
        used = 0
        while used < cap:
            self._step(4)
            used += 4
            states = pb.getJointStates(self.robot, _ARM, physicsClientId=self.cid)
            err = float(np.max(np.abs(np.array([s[0] for s in states]) - target)))
            vel = max(abs(s[1]) for s in states)
            if err < tol and vel < 0.05:
                break

    def check_reachable(self, pos_base: FloatArray, q_api: FloatArray) -> None:
        """Raise `UnreachableError` if the flange target is out of reach (no motion)."""
        target = self.base + pos_base
        # A grip point at or slightly below the table top is allowed (the fingers touch the
        # table and the arm stops there, as reference code that targets a mug's base expects);
        # deeper targets are refused.
        depth = self.spec.table_top_z - _TABLE_PENETRATION - (target[2] - GRIP_OFFSET)
        if depth > 0:
            raise UnreachableError(pos_base, depth, 0.0)
        _, residual = self._ik(target, api_to_flange_quat(q_api), self.joints())
        if residual > _REACH_TOLERANCE:
            raise UnreachableError(pos_base, residual, _REACH_TOLERANCE)

    def move_flange(self, pos_base: FloatArray, q_api: FloatArray) -> None:
        """Move the flange along a straight line to a base-frame pose (IK + position control)."""
        self.check_reachable(pos_base, q_api)
        start_pos, start_q = self.flange_pose()
        goal_pos = np.asarray(pos_base, dtype=float)
        q0 = api_to_flange_quat(start_q)
        q1 = api_to_flange_quat(q_api)
        dist = float(np.linalg.norm(goal_pos - start_pos))
        angle = 2 * math.acos(min(1.0, abs(float(np.dot(q0, q1)))))
        n = max(1, math.ceil(max(dist / _WAYPOINT_STEP, angle / 0.5)))
        seed = self.joints()
        for i in range(1, n + 1):
            t = i / n
            wp = self.base + start_pos + t * (goal_pos - start_pos)
            q, _ = self._ik(wp, _slerp(q0, q1, t), seed)
            final = i == n
            self._run_to(
                q,
                tol=1e-3 if final else 0.03,
                cap=_CAP_STEPS_FINAL if final else _CAP_STEPS_WAYPOINT,
            )
            seed = q

    def set_gripper(self, state: str) -> None:
        """Open or close the fingers and wait until they and the blocks are at rest (≤ 1 s)."""
        self._finger_target = _FINGER_OPEN if state == "open" else 0.0
        self._hold_targets(self._arm_target)
        self.gripper_state = state
        used, calm = 0, 0
        while used < _CAP_STEPS_GRIPPER:
            self._step(4)
            used += 4
            fingers = pb.getJointStates(self.robot, list(_FINGERS), physicsClientId=self.cid)
            moving = max(abs(s[1]) for s in fingers) > 2e-3
            for o in self.spec.blocks:
                v, _ = pb.getBaseVelocity(self.bodies[o.name], physicsClientId=self.cid)
                moving = moving or float(np.linalg.norm(v)) > 5e-3
            calm = 0 if moving else calm + 1
            if used >= 24 and calm >= 3:
                break

    # --- rendering -----------------------------------------------------------------------

    def render_rgbd(
        self, width: int = 640, height: int = 480
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32], CameraInfo]:
        """RGB (uint8 HxWx3), depth (float32 metres along the optical axis, HxW), camera."""
        eye, target, up = _camera_pose()
        view = pb.computeViewMatrix(eye, target, up)
        proj = pb.computeProjectionMatrixFOV(_FOV_DEG, width / height, _NEAR, _FAR)
        _, _, rgba, zbuf, _ = pb.getCameraImage(
            width, height, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=self.cid
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
        z = np.asarray(zbuf, dtype=np.float64).reshape(height, width)
        depth = (_FAR * _NEAR / (_FAR - (_FAR - _NEAR) * z)).astype(np.float32)
        return rgb, depth, camera_info(width, height)
