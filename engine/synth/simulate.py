"""Physics of a synthetic episode: the human hand performs the task plan in MuJoCo.

The wrist follows the plan through a weld to a mocap target; fingers are torque-limited
position servos; objects move only through contact. The kinematic forearm/upper arm are
placed by two-bone IK from a shoulder fixed to the head. Everything needed to render
and to write the episode is recorded per video frame (state snapshots, landmarks, wrist
poses, joint angles, object poses, contacts).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from engine.synth.hand import FOREARM_LENGTH_M, UPPERARM_LENGTH_M
from engine.synth.plan import WristPlan
from engine.synth.scene import CV_TO_MJ_CAM, WorldInfo, quat_wxyz
from engine.synth.tasks import Record

FINGER_GROUPS = ("thumb", "index", "middle", "ring", "pinky", "palm")


@dataclass
class SimResult:
    qpos: np.ndarray  # [N, nq]
    mocap_pos: np.ndarray  # [N, nmocap, 3]
    mocap_quat: np.ndarray  # [N, nmocap, 4] wxyz
    landmarks: np.ndarray  # [N, 21, 3] true world positions
    wrist_pose: np.ndarray  # [N, 4, 4] T_world_wrist
    joint_angles: np.ndarray  # [N, 20] rad
    record: Record
    sim_steps: int


def arm_ik(shoulder: np.ndarray, wrist: np.ndarray, upper: float, fore: float,
           pole: np.ndarray) -> np.ndarray:
    """Elbow position of a two-bone arm reaching ``wrist`` from ``shoulder``; the elbow
    bends toward ``pole`` (a direction). Straightens when out of reach."""
    d = wrist - shoulder
    L = float(np.linalg.norm(d))
    dn = d / max(L, 1e-9)
    L = min(L, upper + fore - 1e-4)
    a = (upper**2 - fore**2 + L**2) / (2 * L)
    h = np.sqrt(max(upper**2 - a**2, 0.0))
    p = pole - pole.dot(dn) * dn
    p = p / max(np.linalg.norm(p), 1e-9)
    return shoulder + a * dn + h * p


def _capsule_pose(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body pose placing a capsule (along local z) centred between a and b."""
    z = b - a
    z = z / np.linalg.norm(z)
    x = np.cross([0, 1.0, 0], z)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([1.0, 0, 0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return (a + b) / 2, quat_wxyz(np.stack([x, y, z], axis=1))


class HumanSim:
    """Steps one world with its plan; ``run`` records N video frames."""

    def __init__(self, info: WorldInfo, plan: WristPlan, T_world_cam: np.ndarray, fps: float,
                 hand_scale: float):
        self.info = info
        self.m = info.model
        self.d = mujoco.MjData(self.m)
        self.plan = plan
        self.T_world_cam = T_world_cam
        self.fps = fps
        self.s = hand_scale
        m, h = self.m, info.hand
        self.mocap_target = m.body_mocapid[m.body(h["target"]).id]
        self.mocap_fore = m.body_mocapid[m.body(h["forearm"]).id]
        self.mocap_upper = m.body_mocapid[m.body(h["upperarm"]).id]
        self.mocap_head = m.body_mocapid[m.body("head").id]
        self.root_body = m.body(h["root"]).id
        self.root_qadr = m.jnt_qposadr[m.joint(h["prefix"] + "root").id]
        self.joint_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in h["joints"]])
        self.act_ids = np.array([m.actuator(n + "_act").id for n in h["joints"]])
        self.site_ids = np.array([m.site(n).id for n in h["landmark_sites"]])
        self.geom_group = {}
        for gname, gids in info.fingertip_geom_ids.items():
            for g in gids:
                self.geom_group[g] = FINGER_GROUPS.index(gname)
        self.human = set(info.human_geom_ids)
        self.obj_of_geom = {}
        for name, gids in info.object_geom_ids.items():
            for g in gids:
                self.obj_of_geom[g] = name

    # -- kinematic parts -----------------------------------------------------------
    def _set_kinematics(self, k: int, t: float) -> None:
        m, d = self.m, self.d
        pos, R, fingers = self.plan(t)
        d.mocap_pos[self.mocap_target] = pos
        d.mocap_quat[self.mocap_target] = quat_wxyz(R)
        d.ctrl[self.act_ids] = fingers
        Tc = self.T_world_cam[k]
        d.mocap_pos[self.mocap_head] = Tc[:3, 3]
        d.mocap_quat[self.mocap_head] = quat_wxyz(Tc[:3, :3] @ CV_TO_MJ_CAM)
        # arm from a shoulder fixed below/right of the head (heading-aligned)
        fwd = Tc[:3, 2].copy()
        fwd[2] = 0
        fwd /= max(np.linalg.norm(fwd), 1e-9)
        right = np.cross(fwd, [0, 0, 1.0])
        side = 1.0 if self.info.hand["prefix"].startswith("right") else -1.0
        shoulder = Tc[:3, 3] + side * 0.19 * right - 0.03 * fwd + np.array([0, 0, -0.26])
        wrist = d.xpos[self.root_body].copy()
        upper, fore = UPPERARM_LENGTH_M * self.s, FOREARM_LENGTH_M * self.s
        reach = wrist - shoulder
        dist = float(np.linalg.norm(reach))
        if dist > 0.97 * (upper + fore):  # the person leans: the shoulder follows the hand
            shoulder = wrist - reach / dist * 0.97 * (upper + fore)
        elbow = arm_ik(shoulder, wrist, upper, fore, pole=side * right + np.array([0, 0, -1.2]))
        d.mocap_pos[self.mocap_fore], d.mocap_quat[self.mocap_fore] = _capsule_pose(wrist, elbow)
        d.mocap_pos[self.mocap_upper], d.mocap_quat[self.mocap_upper] = _capsule_pose(elbow, shoulder)

    def reset(self) -> None:
        m, d = self.m, self.d
        mujoco.mj_resetData(m, d)
        pos, R, fingers = self.plan(0.0)
        d.qpos[self.root_qadr:self.root_qadr + 3] = pos
        d.qpos[self.root_qadr + 3:self.root_qadr + 7] = quat_wxyz(R)
        d.qpos[self.joint_qadr] = fingers
        mujoco.mj_forward(m, d)
        self._set_kinematics(0, 0.0)
        mujoco.mj_forward(m, d)

    def _contacts(self, human_flags, finger_flags, pair_flags, pairs) -> None:
        d = self.d
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            o1, o2 = self.obj_of_geom.get(g1), self.obj_of_geom.get(g2)
            h1, h2 = g1 in self.human, g2 in self.human
            if (h1 and o2) or (h2 and o1):
                obj = o2 if h1 else o1
                hg = g1 if h1 else g2
                human_flags[obj] = True
                grp = self.geom_group.get(hg)
                if grp is not None:
                    finger_flags[obj][grp] = True
            if o1 and o2:
                key = "|".join(sorted((o1, o2)))
                if key in pairs:
                    pair_flags[key] = True

    def run(self, n_frames: int, contact_pairs=()) -> SimResult:
        m, d = self.m, self.d
        self.reset()
        names = [o.name for o in self.info.objects]
        body_ids = [self.info.object_body_ids[n] for n in names]
        N = n_frames
        qpos = np.zeros((N, m.nq))
        mpos = np.zeros((N, m.nmocap, 3))
        mquat = np.zeros((N, m.nmocap, 4))
        lms = np.zeros((N, 21, 3))
        wrist = np.zeros((N, 4, 4))
        ang = np.zeros((N, len(self.joint_qadr)))
        poses = {n: np.zeros((N, 4, 4)) for n in names}
        hc = {n: np.zeros(N, bool) for n in names}
        fc = {n: np.zeros((N, 6), bool) for n in names}
        pairs = {"|".join(sorted(p)) for p in contact_pairs}
        pc = {p: np.zeros(N, bool) for p in pairs}
        steps = 0
        dt_frame = 1.0 / self.fps
        pending = sorted(self.plan.feedback, key=lambda f: f[0])
        for k in range(N):
            t = k * dt_frame
            while pending and t >= pending[0][0]:
                _, name, planned, *point = pending.pop(0)
                b = self.info.object_body_ids[name]
                local = np.asarray(point[0]) if point else np.zeros(3)
                observed = d.xpos[b] + d.xmat[b].reshape(3, 3) @ local
                self.plan.shift_after(t, np.asarray(planned) - observed)
            if k > 0:
                self._set_kinematics(k, t)
                hflags = {n: False for n in names}
                fflags = {n: np.zeros(6, bool) for n in names}
                pflags = {p: False for p in pairs}
                for _ in range(self.info.substeps):
                    mujoco.mj_step(m, d)
                    steps += 1
                    self._contacts(hflags, fflags, pflags, pairs)
                # kinematic arm follows the wrist where physics put it this frame
                self._set_kinematics(k, t)
                mujoco.mj_kinematics(m, d)
                for n in names:
                    hc[n][k] = hflags[n]
                    fc[n][k] = fflags[n]
                for p in pairs:
                    pc[p][k] = pflags[p]
            if not np.all(np.isfinite(d.qpos)):
                raise RuntimeError(f"simulation diverged at frame {k} (t={t:.2f} s)")
            qpos[k] = d.qpos
            mpos[k] = d.mocap_pos
            mquat[k] = d.mocap_quat
            lms[k] = d.site_xpos[self.site_ids]
            wrist[k, :3, :3] = d.xmat[self.root_body].reshape(3, 3)
            wrist[k, :3, 3] = d.xpos[self.root_body]
            wrist[k, 3, 3] = 1
            ang[k] = d.qpos[self.joint_qadr]
            for n, b in zip(names, body_ids):
                T = np.eye(4)
                T[:3, :3] = d.xmat[b].reshape(3, 3)
                T[:3, 3] = d.xpos[b]
                poses[n][k] = T
        rec = Record(object_poses=poses, human_contact=hc, finger_contact=fc, pair_contact=pc,
                     table_top_z=self.info.table_top_z)
        return SimResult(qpos, mpos, mquat, lms, wrist, ang, rec, steps)

    def restore(self, res: SimResult, k: int) -> mujoco.MjData:
        """Put frame k's recorded state into the sim data (for rendering)."""
        self.d.qpos[:] = res.qpos[k]
        self.d.mocap_pos[:] = res.mocap_pos[k]
        self.d.mocap_quat[:] = res.mocap_quat[k]
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_camlight(self.m, self.d)  # camera poses are not part of mj_kinematics
        return self.d

