"""The synthetic world with a robot hand in place of the human: where policies are
evaluated closed loop, and where given controls are replayed ("expert" observations).

For (task, seed, :class:`~engine.config.SynthConfig`) the world is exactly the human
episode's before physics (:func:`engine.synth.generate.draw_episode`): the same room,
table and appearance, the objects at the seed's initial placement, and the same egocentric
camera trajectory ``T_world_cam`` [N,4,4] (N = the human episode's frame count). The human
hand and arm are left out; a robot hand (any :class:`~engine.robots.Embodiment`, default
the XHand) on its floating wrist is built in their place, position-controlled as in
:mod:`engine.sim.scene`: one control step per video frame, ``substeps`` physics steps
each, ``ctrl`` = the robot's ``nu`` position targets (wrist x, y, z [m], roll, pitch, yaw
[rad], then its finger joints [rad]). Real MuJoCo physics (the world's own objects,
masses and frictions) and rendering (``MUJOCO_GL=egl`` on a GPU host, OSMesa/llvmpipe on
the CPU).

**Frames.** Everything the robot reads or is commanded in — ``proprio()``, ``step(ctrl)``
— is in the *simulator frame* of the pipeline (``engine.twin.align``), because that is
the frame of the store's ``obs/proprio`` and ``action`` columns a policy is trained on:
``T_sim_world`` is the twin's alignment of this episode with the task object's true
initial position as the objects' centre (what the twin does when object poses are given:
``robot_base_distance_m`` ahead of the robot base along the camera → object direction,
heights kept). Pass ``T_sim_world`` to use another alignment (e.g. a real-camera twin's).
The robot's wrist base is placed at ``T_world_sim``, so its joint values *are* the
sim-frame wrist pose and need no conversion (no Euler re-wrapping either).

**Start pose.** Default: the human's planned wrist pose at t = 0 of that seed's episode
(the retargeting target of its first frame: the retarget's wrist offset is 0 by default)
in the sim frame, fingers at the robot's ``open_pose`` (the posture the retargeting IK
regularises toward). Deterministic from (task, seed, config), needs neither the human
physics nor the IK, and works for any embodiment. ``start_q`` [nq] overrides it (replay
a solved trajectory from its own first state: ``SolveArtifact.qpos[0, :nq]``).

**Success** is the task's own rule, ``Task.success(setup, Record)``, on the recorded
object trajectories; the :class:`~engine.synth.tasks.Record` is built as the human
simulation builds it (object body poses after each control step; contact flags OR-ed over
the step's physics substeps), with the robot's collision geoms in the human's place:
``human_contact[obj]`` = any robot geom touches the object, ``finger_contact[obj]`` [6]
by finger (thumb, index, middle, ring, pinky, palm — a geom counts for the finger of the
nearest finger joint above it, else the palm).

API (``w = RobotWorld("mustard", 2000)``)::

    w.reset()                      # frame 0: robot at the start pose, objects at rest
    w.step(ctrl)                   # ctrl [nu] (sim frame): one control step, frame += 1
    w.render(k=None)               # uint8 [H,W,3] from the camera at frame k (default the
                                   # current frame; clamped to the last camera pose)
    w.proprio()                    # float64 [nq]: the robot's joints, store proprio order
    w.record(); w.success()        # the Record so far; Task.success(setup, record)
    w.replay(ctrl[T,nu])           # reset, T steps, the T + 1 frames rendered + success
    w.check_columns(robot_type, proprio_names, action_names, where)
    w.n_frames, w.proprio_names, w.action_names, w.robot_type, w.T_sim_world, w.fps
    w.close()                      # the GL context (also a context manager)

Controls are clipped to the robot's joint limits; a non-finite control, or physics that
diverges, is a :class:`RobotWorldError` naming the frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from engine.config import SynthConfig
from engine.errors import EgoEngineError
from engine.robots import Embodiment, get_robot, wrist_qpos
from engine.synth.camera import fovy_deg
from engine.synth.generate import EpisodeDraw, draw_episode
from engine.synth.render import FrameRenderer
from engine.synth.scene import CV_TO_MJ_CAM, build_world, quat_wxyz
from engine.synth.simulate import FINGER_GROUPS
from engine.synth.tasks import Record

__all__ = ["ReplayResult", "RobotWorld", "RobotWorldError", "sim_alignment"]

CAMERA = "cam_left"  # the egocentric RGB camera (the left one of the stereo pair)


class RobotWorldError(EgoEngineError, ValueError):
    """Bad use of the robot world (wrong control shape, other robot columns, divergence)."""


@dataclass
class ReplayResult:
    """:meth:`RobotWorld.replay`: ``frames`` uint8 [T+1,H,W,3] (None when not rendered),
    ``proprio`` [T+1,nq] (sim frame), the ``record`` and the task's ``success`` dict."""

    frames: np.ndarray | None
    proprio: np.ndarray
    record: Record
    success: dict


def sim_alignment(draw: EpisodeDraw, robot_base_distance_m: float = 0.6) -> np.ndarray:
    """``T_sim_world`` [4,4] of an episode as the twin aligns it when the object poses are
    given (``engine.twin.align.align_scene``: its objects' centre is the task object's
    frame-0 position, the camera pose is frame 0's; the table height does not enter)."""
    from engine.episode import CameraIntrinsics
    from engine.twin.align import align_scene

    setup = draw.setup
    obj = next(o for o in setup.objects if o.name == setup.task_object)
    K = np.asarray(draw.K, float)
    camera = CameraIntrinsics(width=int(round(2 * K[0, 2] + 1)),
                              height=int(round(2 * K[1, 2] + 1)), K=K)
    return align_scene(None, camera, draw.T_world_cam[0], obj.T_world_obj[:3, 3],
                       robot_base_distance_m=robot_base_distance_m).T_sim_world


class RobotWorld:
    """The synthetic world of (task, seed, cfg) with ``robot`` in the human's place (see the
    module docstring for frames, start pose and success)."""

    def __init__(self, task: str, seed: int, cfg: SynthConfig | None = None,
                 robot: Embodiment | str = "xhand", *, side: str | None = None,
                 T_sim_world: np.ndarray | None = None, start_q: Sequence[float] | None = None,
                 seconds: float | None = None, robot_base_distance_m: float = 0.6) -> None:
        self.cfg = cfg or SynthConfig()
        self.draw = draw_episode(task, seed, self.cfg, seconds)
        self.task_name, self.seed = task, int(seed)
        self.task = self.draw.spec
        self.setup = self.draw.setup
        self.robot = get_robot(robot) if isinstance(robot, str) else robot
        self.side = side or self.task.hand_side
        self.T_sim_world = (sim_alignment(self.draw, robot_base_distance_m)
                            if T_sim_world is None else np.asarray(T_sim_world, float))
        if self.T_sim_world.shape != (4, 4) or not np.isfinite(self.T_sim_world).all():
            raise RobotWorldError(f"T_sim_world must be a finite 4x4 transform, got "
                                  f"shape {self.T_sim_world.shape}")
        self.T_world_sim = np.linalg.inv(self.T_sim_world)
        self.start_q = self.default_start_q() if start_q is None else \
            np.asarray(start_q, float)
        if self.start_q.shape != (self.robot.nq,) or not np.isfinite(self.start_q).all():
            raise RobotWorldError(f"start_q: expected {self.robot.nq} finite joint values "
                                  f"of the {self.robot.name}, got shape {self.start_q.shape}")
        self._built: Any = None
        d = self.draw
        self.info = build_world(
            self.setup.objects, None, d.style, table_top_z=d.table_top_z, fps=self.cfg.fps,
            substeps=self.cfg.substeps, width=self.cfg.width, height=self.cfg.height,
            fovy_deg=fovy_deg(d.K, self.cfg.height),
            stereo_baseline_m=self.cfg.stereo_baseline_m, room=d.room,
            add_agent=self._add_robot)
        m = self.model = self.info.model
        # the solver's scenes integrate implicitly (engine/sim/scene.py): the robot's
        # position-servo gains are tuned for it
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        built = self._built
        self.qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in built.joints])
        self.dofadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in built.joints])
        self.act = np.array([m.actuator(n).id for n in built.actuators])
        if m.nu != self.robot.nu:
            raise RobotWorldError(f"the world has {m.nu} actuators, the {self.robot.name} "
                                  f"{self.robot.nu}")
        self.lower, self.upper = self.robot.lower, self.robot.upper
        self.head = m.body_mocapid[m.body("head").id]
        self.object_names = [o.name for o in self.setup.objects]
        self.object_bodies = [self.info.object_body_ids[n] for n in self.object_names]
        self._geom_object = np.full(m.ngeom, -1, np.int64)
        for k, n in enumerate(self.object_names):
            self._geom_object[self.info.object_geom_ids[n]] = k
        self._geom_group = np.full(m.ngeom, -1, np.int64)  # robot geom -> finger group
        for g in built.collision_geoms:
            gid = m.geom(g).id
            self._geom_group[gid] = self._finger_group(int(m.geom_bodyid[gid]))
        self.pairs = sorted({"|".join(sorted(p)) for p in self.task.contact_pairs})
        self.data = mujoco.MjData(m)
        self._renderer: FrameRenderer | None = None
        self.reset()

    # ------------------------------------------------------------------ building
    def default_start_q(self) -> np.ndarray:
        """[nq]: the human's planned wrist pose at t = 0 (sim frame), fingers open."""
        pos_w, R_w, _ = self.draw.plan(0.0)
        p_sim = self.T_sim_world[:3, :3] @ np.asarray(pos_w, float) + self.T_sim_world[:3, 3]
        R_sim = self.T_sim_world[:3, :3] @ np.asarray(R_w, float)
        return np.concatenate([wrist_qpos(p_sim, R_sim), self.robot.open_q])

    def _add_robot(self, spec: mujoco.MjSpec) -> None:
        """Build the robot with its slides' reference at the start position (sim frame)
        and its base body at ``T_world_sim``: joint values = sim-frame wrist pose."""
        built = self.robot.build(spec, self.side, pos=tuple(self.start_q[:3]), gravcomp=True)
        base = spec.body(built.base)
        base.pos = self.T_world_sim[:3, :3] @ self.start_q[:3] + self.T_world_sim[:3, 3]
        base.quat = quat_wxyz(self.T_world_sim[:3, :3])
        self._built = built

    def _finger_group(self, body: int) -> int:
        """FINGER_GROUPS index of the finger whose joint moves ``body`` (else the palm)."""
        m = self.model
        fingers = {self._built.prefix + j.name: j.finger for j in self.robot.finger_joints}
        b = body
        while b > 0:
            for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
                f = fingers.get(m.joint(j).name)
                if f is not None:
                    return FINGER_GROUPS.index(f) if f in FINGER_GROUPS else 5
            b = int(m.body_parentid[b])
        return FINGER_GROUPS.index("palm")

    # ------------------------------------------------------------------ names
    @property
    def n_frames(self) -> int:
        """Frames of the human episode of this (task, seed, config)."""
        return int(self.draw.n)

    @property
    def fps(self) -> float:
        return float(self.cfg.fps)

    @property
    def nu(self) -> int:
        return int(self.robot.nu)

    @property
    def robot_type(self) -> str:
        return self.robot.robot_type

    @property
    def proprio_names(self) -> list[str]:
        return self.robot.proprio_names(self.side)

    @property
    def action_names(self) -> list[str]:
        return self.robot.action_names(self.side)

    @property
    def T_world_cam(self) -> np.ndarray:
        return self.draw.T_world_cam

    @property
    def K(self) -> np.ndarray:
        return self.draw.K

    def check_columns(self, robot_type: str | None, proprio_names: Sequence[str],
                      action_names: Sequence[str], where: str) -> None:
        """Refuse columns other than this world's robot's (one error naming ``where``)."""
        for what, want, got in (("robot_type", self.robot_type, robot_type),
                                ("proprio_names", self.proprio_names, list(proprio_names)),
                                ("action_names", self.action_names, list(action_names))):
            if got != want:
                raise RobotWorldError(
                    f"{where}: {what} {_short(got)} is not the world's robot "
                    f"({self.robot.name}, {self.side} hand: {what} {_short(want)})")

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Frame 0: robot at the start pose holding it, objects at their initial poses."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self.qadr] = self.start_q
        d.ctrl[self.act] = self.start_q
        self._set_camera(0)
        mujoco.mj_forward(m, d)
        self.frame = 0
        n = len(self.object_names)
        self._poses: list[np.ndarray] = [self._object_poses()]
        self._contact: list[np.ndarray] = [np.zeros(n, bool)]
        self._fingers: list[np.ndarray] = [np.zeros((n, 6), bool)]
        self._pair: list[np.ndarray] = [np.zeros(len(self.pairs), bool)]

    def proprio(self) -> np.ndarray:
        """float64 [nq]: the robot's joint values (store proprio order, sim frame)."""
        return self.data.qpos[self.qadr].copy()

    def _object_poses(self) -> np.ndarray:
        d = self.data
        T = np.tile(np.eye(4), (len(self.object_bodies), 1, 1))
        for k, b in enumerate(self.object_bodies):
            T[k, :3, :3] = d.xmat[b].reshape(3, 3)
            T[k, :3, 3] = d.xpos[b]
        return T

    def step(self, ctrl: Sequence[float]) -> None:
        """One control step: hold ``ctrl`` [nu] (clipped to the joint limits) for
        ``substeps`` physics steps; frame += 1 and its record row is appended."""
        c = np.asarray(ctrl, float)
        if c.shape != (self.nu,):
            raise RobotWorldError(f"ctrl: expected [{self.nu}] position targets of the "
                                  f"{self.robot.name}, got shape {list(c.shape)}")
        if not np.isfinite(c).all():
            raise RobotWorldError(f"ctrl at frame {self.frame}: not finite")
        m, d = self.model, self.data
        d.ctrl[self.act] = np.clip(c, self.lower, self.upper)
        n = len(self.object_names)
        touch = np.zeros(n, bool)
        fingers = np.zeros((n, 6), bool)
        pair = np.zeros(len(self.pairs), bool)
        for _ in range(self.info.substeps):
            mujoco.mj_step(m, d)
            if d.ncon:
                self._contacts(touch, fingers, pair)
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            raise RobotWorldError(f"simulation diverged at frame {self.frame + 1} "
                                  f"(t = {(self.frame + 1) / self.fps:.2f} s)")
        self.frame += 1
        self._poses.append(self._object_poses())
        self._contact.append(touch)
        self._fingers.append(fingers)
        self._pair.append(pair)

    def _contacts(self, touch: np.ndarray, fingers: np.ndarray, pair: np.ndarray) -> None:
        con = self.data.contact
        g1, g2 = np.asarray(con.geom1), np.asarray(con.geom2)
        o1, o2 = self._geom_object[g1], self._geom_object[g2]
        r1, r2 = self._geom_group[g1], self._geom_group[g2]
        for obj, grp in ((o2, r1), (o1, r2)):
            hit = (obj >= 0) & (grp >= 0)
            touch[obj[hit]] = True
            fingers[obj[hit], grp[hit]] = True
        if self.pairs:
            both = (o1 >= 0) & (o2 >= 0)
            for a, b in zip(o1[both], o2[both]):
                key = "|".join(sorted((self.object_names[a], self.object_names[b])))
                if key in self.pairs:
                    pair[self.pairs.index(key)] = True

    def record(self) -> Record:
        """The :class:`Record` of frames 0..frame (arrays with leading dim frame + 1)."""
        poses = np.stack(self._poses)
        contact, fingers, pair = (np.stack(self._contact), np.stack(self._fingers),
                                  np.stack(self._pair))
        names = self.object_names
        return Record(object_poses={n: poses[:, k] for k, n in enumerate(names)},
                      human_contact={n: contact[:, k] for k, n in enumerate(names)},
                      finger_contact={n: fingers[:, k] for k, n in enumerate(names)},
                      pair_contact={p: pair[:, k] for k, p in enumerate(self.pairs)},
                      table_top_z=float(self.info.table_top_z))

    def success(self) -> dict:
        """The task's own success rule on the record so far (``success``, ``criteria``,
        ``rule``)."""
        return self.task.success(self.setup, self.record())

    # ------------------------------------------------------------------ rendering
    def _set_camera(self, k: int) -> int:
        k = int(min(max(k, 0), self.n_frames - 1))
        T = self.T_world_cam[k]
        self.data.mocap_pos[self.head] = T[:3, 3]
        self.data.mocap_quat[self.head] = quat_wxyz(T[:3, :3] @ CV_TO_MJ_CAM)
        return k

    def render(self, frame_index: int | None = None) -> np.ndarray:
        """uint8 [H,W,3] of the current state from the egocentric camera at
        ``frame_index`` (default the current frame; clamped to the last camera pose)."""
        if self._renderer is None:
            self._renderer = FrameRenderer(self.model, self.cfg.width, self.cfg.height)
        self._set_camera(self.frame if frame_index is None else frame_index)
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        rgb, _ = self._renderer.rgb_depth(self.data, CAMERA, depth=False)
        return rgb

    def replay(self, ctrl: np.ndarray, render: bool = True) -> ReplayResult:
        """Reset, then execute the controls ``ctrl`` [T,nu] (row t leads frame t to t + 1,
        as the store's ``action`` and the solver's ``ctrl``); the T + 1 frames from the
        episode's camera (``render``), the proprio, the record and the task's success."""
        c = np.asarray(ctrl, float)
        if c.ndim != 2 or c.shape[1] != self.nu:
            raise RobotWorldError(f"ctrl: expected [T,{self.nu}] position targets of the "
                                  f"{self.robot.name}, got shape {list(c.shape)}")
        self.reset()
        frames = [self.render()] if render else None
        proprio = [self.proprio()]
        for row in c:
            self.step(row)
            proprio.append(self.proprio())
            if frames is not None:
                frames.append(self.render())
        return ReplayResult(None if frames is None else np.stack(frames), np.stack(proprio),
                            self.record(), self.success())

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> RobotWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _short(v: Any, n: int = 3) -> str:
    """A list shown by its first ``n`` entries and its length."""
    if isinstance(v, list):
        head = ", ".join(repr(x) for x in v[:n])
        return f"[{head}{', ...' if len(v) > n else ''}] ({len(v)})"
    return repr(v)
