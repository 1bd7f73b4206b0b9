"""Scripted privileged-state expert for LIBERO pick-and-place ("put X in Y") tasks.

The expert generates the demonstrations that the pi0-class base policy is behaviour-cloned on
(``tarc-vla demos``, then ``tarc-vla pretrain``). It reads the simulator's true state -- end-effector pose, finger positions,
the object's collision boxes and the target's containment region -- never the cameras, so it runs
with the renderer off. Its actions follow LIBERO's OSC_POSE delta convention (7-D in [-1, 1] at
20 Hz): ``a[0:3]`` world-frame position delta (x 0.05 m), ``a[3:6]`` world-frame axis-angle
rotation delta (x 0.5 rad), ``a[6]`` gripper (-1 open, +1 close).

Control law: a P-controller towards a waypoint, ``a_pos = clip(k_p (target - eef), -1, 1)``, with
the gripper held pointing straight down at a yaw that puts the fingers across the object's narrow
side (rotation command ``clip(k_r * axis_angle(R_target R_eef^T), -1, 1)``). Waypoints come in
phases (:class:`Phase`): hover above the object, descend to its centre (near the top for tall
objects), close, lift (start over if the object did not come up), carry over the region, lower
into it, open, retreat. A phase that overruns its timeout restarts the sequence, so a slipped
grasp is retried.

Accepts any task whose goal is one ``(In object region)`` predicate (:func:`pick_place_spec`);
measured on libero_90's LIVING_ROOM_SCENE1-3 "pick up the ... and put it in the basket/tray"
family (success rates in ``benchmarks/results/vla_expert.md``); the drawer and desk-caddy tasks
with the same goal form are untested.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

#: End-effector orientation that points the gripper straight down with the fingers closing along
#: world y (columns: the gripper's x, y, z axes in the world frame). Yaw rotates it about world z.
TOP_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass
class ExpertConfig:
    """Gains, waypoint offsets and phase lengths (defaults: tuned on libero_90 task 57)."""

    pos_gain: float = 20.0  # a_pos = clip(pos_gain * (target - eef), -1, 1); 1 ~ 1 cm per step
    rot_gain: float = 3.0  # a_rot = clip(rot_gain * axis-angle error [rad], -1, 1)
    descend_speed: float = 0.5  # |a_pos| cap while descending onto the object (slower, no push)
    hover_height: float = 0.10  # hover this far above the grasp point before descending [m]
    grasp_depth: float = 0.03  # grasp at the object's centre, but at most this far below its top [m]
    carry_clearance: float = 0.06  # object bottom this far above the region's top while carrying [m]
    place_depth: float = 0.03  # lower the object centre to this far below the region's top [m]
    reach_tol: float = 0.01  # waypoint reached when the position error is below this [m]
    grasp_tol: float = 0.006  # tighter tolerance at the grasp point [m]
    rot_tol: float = 0.15  # orientation reached below this error [rad] (hover only)
    close_steps: int = 12  # steps with the gripper closing before the lift
    open_steps: int = 10  # steps with the gripper opening at the target
    lift_check: float = 0.03  # the object must have risen this much by the end of the lift [m]
    phase_timeout: int = 80  # a phase longer than this restarts the sequence (steps)
    yaw_step_deg: float = 5.0  # resolution of the grasp-yaw search
    yaw_slack: float = 0.004  # prefer the smallest yaw among widths within this of the best [m]


class Phase(enum.Enum):
    HOVER = "hover"
    DESCEND = "descend"
    CLOSE = "close"
    LIFT = "lift"
    CARRY = "carry"
    LOWER = "lower"
    RELEASE = "release"
    RETREAT = "retreat"
    DONE = "done"


@dataclass(frozen=True)
class PickPlaceSpec:
    """What to move where: the object's body name and the containment region's site name."""

    object_name: str
    region_name: str


def pick_place_spec(goal_state: list) -> PickPlaceSpec:
    """Read the spec from a BDDL goal; only a single ``(In object region)`` goal is supported."""
    if len(goal_state) != 1 or len(goal_state[0]) != 3 or str(goal_state[0][0]).lower() != "in":
        raise ValueError(
            f"the scripted expert handles goals of the form [('in', object, region)], got {goal_state}"
        )
    _, obj, region = goal_state[0]
    return PickPlaceSpec(object_name=str(obj), region_name=str(region))


@dataclass
class PrivilegedState:
    """One step of simulator truth the expert acts on (world frame, metres)."""

    eef_pos: np.ndarray  # (3,) grip site position
    eef_mat: np.ndarray  # (3, 3) end-effector orientation (the OSC controller's ee_ori_mat)
    gripper_qpos: np.ndarray  # (2,) finger joint positions (open ~ +-0.039)
    obj_corners: np.ndarray  # (K, 3) corners of the object's collision boxes
    region_lo: np.ndarray  # (3,) lower corner of the success region (LIBERO's in_box test)
    region_hi: np.ndarray  # (3,) upper corner

    @property
    def obj_lo(self) -> np.ndarray:
        return self.obj_corners.min(axis=0)

    @property
    def obj_hi(self) -> np.ndarray:
        return self.obj_corners.max(axis=0)

    @property
    def obj_center(self) -> np.ndarray:
        return 0.5 * (self.obj_lo + self.obj_hi)


def _collision_geoms(model, body_id: int) -> list[int]:
    """Collision geoms of a body and its descendants (LIBERO objects: boxes, meshes, cylinders)."""
    bodies = {body_id}
    for b in range(model.nbody):  # children come after parents in MuJoCo's body order
        if model.body_parentid[b] in bodies:
            bodies.add(b)
    return [
        g for g in range(model.ngeom)
        if model.geom_bodyid[g] in bodies and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]


class StateReader:
    """Reads :class:`PrivilegedState` from a LIBERO robosuite env (the un-wrapped task env).

    ``env`` is LIBERO's problem env (``ControlEnv(...).env``, or ``vec.envs[i].unwrapped._env.env``
    in lerobot's vector env). The object's geometry is taken from MuJoCo's per-geom bounding boxes.
    """

    _SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)

    def __init__(self, env, spec: PickPlaceSpec):
        if spec.object_name not in env.obj_body_id:
            raise ValueError(f"object {spec.object_name!r} not in the scene: {sorted(env.obj_body_id)}")
        if spec.region_name not in env.object_sites_dict:
            raise ValueError(f"region {spec.region_name!r} not in the scene: {sorted(env.object_sites_dict)}")
        self.env = env
        self.spec = spec
        self._geoms = _collision_geoms(env.sim.model._model, env.obj_body_id[spec.object_name])
        if not self._geoms:
            raise ValueError(f"object {spec.object_name!r} has no collision geometry")

    def read(self) -> PrivilegedState:
        env = self.env
        model, data = env.sim.model._model, env.sim.data._data
        robot = env.robots[0]
        corners = []
        for g in self._geoms:
            center, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
            local = center + self._SIGNS * half  # (8, 3) in the geom frame
            mat = data.geom_xmat[g].reshape(3, 3)
            corners.append(data.geom_xpos[g] + local @ mat.T)
        site = env.object_sites_dict[self.spec.region_name]
        pos = env.sim.data.get_site_xpos(self.spec.region_name)
        half = np.abs(env.sim.data.get_site_xmat(self.spec.region_name) @ site.size)
        lo = pos - half
        lo[2] -= 0.01  # LIBERO's in_box lowers the bottom by 1 cm
        return PrivilegedState(
            eef_pos=np.array(data.site_xpos[robot.eef_site_id]),
            eef_mat=np.array(robot.controller.ee_ori_mat),
            gripper_qpos=np.array(data.qpos[robot._ref_gripper_joint_pos_indexes]),
            obj_corners=np.concatenate(corners),
            region_lo=lo,
            region_hi=pos + half,
        )


def grasp_yaw(corners: np.ndarray, step_deg: float = 5.0, slack: float = 0.004) -> tuple[float, float]:
    """Yaw (about world z, in [-90, 90) degrees) that closes the fingers across the object's
    narrowest horizontal width; among widths within ``slack`` of the best, the smallest |yaw|.
    Returns (yaw [rad], width [m])."""
    yaws = np.deg2rad(np.arange(-90.0, 90.0, step_deg))
    xy = corners[:, :2] - corners[:, :2].mean(axis=0)
    closing = np.stack([-np.sin(yaws), np.cos(yaws)], axis=1)  # world y rotated by yaw
    proj = xy @ closing.T  # (K, n_yaw)
    widths = proj.max(axis=0) - proj.min(axis=0)
    ok = np.flatnonzero(widths <= widths.min() + slack)
    best = ok[np.argmin(np.abs(yaws[ok]))]
    return float(yaws[best]), float(widths[best])


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class PickPlaceExpert:
    """Waypoint P-controller over :class:`Phase` s; call :meth:`reset` then :meth:`act` each step."""

    def __init__(self, config: ExpertConfig | None = None):
        self.cfg = config or ExpertConfig()
        self.phase = Phase.HOVER
        self.restarts = 0
        self._t = 0  # steps spent in the current phase

    # -- bookkeeping ---------------------------------------------------------------------------
    def reset(self, state: PrivilegedState) -> None:
        self.restarts = 0
        self._begin_attempt(state)

    def _begin_attempt(self, state: PrivilegedState) -> None:
        """Fix the grasp for this attempt from where the object lies now."""
        self._yaw, self._width = grasp_yaw(state.obj_corners, self.cfg.yaw_step_deg, self.cfg.yaw_slack)
        self._rest_z = state.obj_center[2]
        self._enter(Phase.HOVER)

    def _enter(self, phase: Phase) -> None:
        self.phase = phase
        self._t = 0

    def _restart(self, state: PrivilegedState) -> None:
        self.restarts += 1
        self._begin_attempt(state)

    # -- control ---------------------------------------------------------------------------------
    def _command(self, state, target, gripper, speed=1.0) -> np.ndarray:
        pos = np.clip(self.cfg.pos_gain * (target - state.eef_pos), -speed, speed)
        err = Rotation.from_matrix(_rot_z(self._yaw) @ TOP_DOWN @ state.eef_mat.T).as_rotvec()
        rot = np.clip(self.cfg.rot_gain * err, -1.0, 1.0)
        return np.concatenate([pos, rot, [gripper]]).astype(np.float32)

    def _rot_error(self, state) -> float:
        return float(np.linalg.norm(
            Rotation.from_matrix(_rot_z(self._yaw) @ TOP_DOWN @ state.eef_mat.T).as_rotvec()))

    def _carry_z(self, state) -> float:
        """eef height that keeps the object's bottom ``carry_clearance`` above the region's top."""
        grip_above_bottom = state.eef_pos[2] - state.obj_lo[2]
        return float(state.region_hi[2] + self.cfg.carry_clearance + max(grip_above_bottom, 0.0))

    def act(self, state: PrivilegedState) -> np.ndarray:
        cfg = self.cfg
        self._t += 1
        if self._t > cfg.phase_timeout and self.phase not in (Phase.DONE,):
            self._restart(state)
        c = state.obj_center
        # tall objects (bottles) are grasped near the top, so the hand does not hit them
        grasp = np.array([c[0], c[1], max(c[2], state.obj_hi[2] - cfg.grasp_depth)])
        region_c = 0.5 * (state.region_lo + state.region_hi)
        # offset from the object centre to the grip point (valid once the object is held)
        held = state.eef_pos - c

        if self.phase is Phase.HOVER:
            target = grasp + [0.0, 0.0, cfg.hover_height]
            if np.linalg.norm(target - state.eef_pos) < cfg.reach_tol and self._rot_error(state) < cfg.rot_tol:
                self._enter(Phase.DESCEND)
            return self._command(state, target, -1.0)
        if self.phase is Phase.DESCEND:
            if np.linalg.norm(grasp - state.eef_pos) < cfg.grasp_tol:
                self._enter(Phase.CLOSE)
            return self._command(state, grasp, -1.0, speed=cfg.descend_speed)
        if self.phase is Phase.CLOSE:
            if self._t >= cfg.close_steps:
                self._lift_target = np.array([state.eef_pos[0], state.eef_pos[1], self._carry_z(state)])
                self._enter(Phase.LIFT)
            return self._command(state, grasp, 1.0)
        if self.phase is Phase.LIFT:
            target = self._lift_target
            if abs(target[2] - state.eef_pos[2]) < cfg.reach_tol:
                if c[2] - self._rest_z < cfg.lift_check:  # closed on nothing / slipped: start over
                    self._restart(state)
                    return self._command(state, state.eef_pos, -1.0)
                self._enter(Phase.CARRY)
            return self._command(state, target, 1.0)
        if self.phase is Phase.CARRY:
            target = np.array([region_c[0] + held[0], region_c[1] + held[1], self._lift_target[2]])
            if np.linalg.norm(target - state.eef_pos) < cfg.reach_tol:
                self._enter(Phase.LOWER)
            return self._command(state, target, 1.0)
        if self.phase is Phase.LOWER:
            place_z = state.region_hi[2] - cfg.place_depth
            target = np.array([region_c[0] + held[0], region_c[1] + held[1], place_z + held[2]])
            if np.linalg.norm(target - state.eef_pos) < cfg.reach_tol:
                self._enter(Phase.RELEASE)
            return self._command(state, target, 1.0)
        if self.phase is Phase.RELEASE:
            if self._t >= cfg.open_steps:
                self._retreat_target = state.eef_pos + [0.0, 0.0, cfg.hover_height]
                self._enter(Phase.RETREAT)
            return self._command(state, state.eef_pos, -1.0)
        if self.phase is Phase.RETREAT:
            if np.linalg.norm(self._retreat_target - state.eef_pos) < cfg.reach_tol:
                self._enter(Phase.DONE)
            return self._command(state, self._retreat_target, -1.0)
        return self._command(state, state.eef_pos, -1.0)  # DONE: hold still, open
