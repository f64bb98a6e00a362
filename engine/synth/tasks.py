"""The four tasks of the paper's Aria set, each with randomised initial poses (paper,
appendix "Real Robot Experiments Setup"), one scripted human plan, and the paper's
success criterion evaluated on the simulated object trajectories.

All positions in the world frame (z up, metres); ``zt`` is the table-top height.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from engine.synth import objects as O
from engine.synth.plan import POSTURES, Keyframe, WristPlan, frame_from_axes

UP = np.array([0.0, 0.0, 1.0])
TASKS = ("mustard", "drawer", "hammer", "flower")


def pose(xyz, yaw=0.0, R=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix() if R is None else R
    T[:3, 3] = xyz
    return T


@dataclass
class TaskSetup:
    """Objects (with initial poses) and what the plan and the success check need."""

    objects: list
    task_object: str
    targets: dict = field(default_factory=dict)


@dataclass
class Record:
    """What the simulation recorded per video frame (arrays with leading dim N)."""

    object_poses: dict  # name -> [N,4,4] T_world_obj
    human_contact: dict  # name -> [N] bool (any human geom touching the object)
    finger_contact: dict  # name -> [N,6] bool (thumb,index,middle,ring,pinky,palm)
    pair_contact: dict  # "a|b" -> [N] bool for task-relevant object pairs
    table_top_z: float


class Task:
    name: str = ""
    hand_side: str = "right"
    natural_duration_s: float = 8.0
    contact_pairs: tuple = ()

    def setup(self, rng: np.random.Generator, zt: float) -> TaskSetup:
        raise NotImplementedError

    def plan(self, setup: TaskSetup, zt: float, hand_scale: float) -> WristPlan:
        raise NotImplementedError

    def success(self, setup: TaskSetup, rec: Record) -> dict:
        raise NotImplementedError


# ------------------------------------------------------------------ shared helpers
def rest_pose(zt: float) -> tuple[np.ndarray, np.ndarray]:
    """Right wrist near the body, palm down-left, fingers forward."""
    R = frame_from_axes([0.25, 1.0, -0.25], [0.4, -0.1, 1.0])
    return np.array([0.30, -0.06, zt + 0.16]), R


def side_grasp(c_xy, z_grasp: float, radius: float, approach_dir, hand_scale: float,
               press_m: float = 0.003):
    """Wrist pose of a right-hand cylindrical side grasp: palm against a vertical cylinder
    of ``radius`` whose axis passes through ``c_xy``, at height ``z_grasp``; thumb up.
    ``approach_dir``: horizontal direction from the hand to the object."""
    u = np.array([approach_dir[0], approach_dir[1], 0.0])
    u /= np.linalg.norm(u)
    z_h = -u
    x_h = np.cross(UP, z_h)
    R = frame_from_axes(x_h, z_h)
    s = hand_scale
    # the cylinder lies across the distal palm and proximal phalanges (power grasp)
    axis_local = np.array([0.092 * s, 0.004 * s, -(0.0155 * s + radius - press_m)])
    c = np.array([c_xy[0], c_xy[1], z_grasp])
    return c - R @ axis_local, R


def top_grasp(c, heading_xy, palm_clearance_m: float, hand_scale: float, ax_m: float = 0.068):
    """Wrist pose of a right-hand grasp from above: palm down, fingers pointing along the
    horizontal ``heading_xy``, thumb opposing the fingers across ``c`` (the object point that
    should sit under the palm, between thumb and fingers). ``palm_clearance_m``: distance
    from the palm surface down to ``c``."""
    x_h = np.array([heading_xy[0], heading_xy[1], 0.0])
    R = frame_from_axes(x_h, UP)
    s = hand_scale
    local = np.array([ax_m * s, 0.0, -(0.0155 * s + palm_clearance_m)])
    return np.asarray(c, float) - R @ local, R


def side_pick_place(obj_xy, z_grasp, radius, place_xy, place_dz, zt, s,
                    approach=(-1.0, 0.35), t0=0.0):
    """Keyframes: reach above-beside the object, descend, slide the palm onto it, wrap,
    lift, carry to ``place_xy`` (raised by ``place_dz``), lower, release, retract."""
    u = np.array([approach[0], approach[1], 0.0])
    u /= np.linalg.norm(u)
    w_grasp, R = side_grasp(obj_xy, z_grasp, radius, u[:2], s)
    up = np.array([0, 0, 1.0])
    w_side = w_grasp - 0.035 * u
    lift = 0.13 * up
    dxy = np.append(np.asarray(place_xy) - np.asarray(obj_xy), 0.0)
    w_place = w_grasp + dxy + place_dz * up
    p0, R0 = rest_pose(zt)
    o, wr = POSTURES["open"], POSTURES["wrap"]
    return [Keyframe(t0 + 0.0, p0, R0, POSTURES["relaxed"], "rest"),
            Keyframe(t0 + 1.2, w_side + 0.12 * up, R, o, "reach"),
            Keyframe(t0 + 1.8, w_side, R, o, "descend"),
            Keyframe(t0 + 2.3, w_grasp, R, o, "approach"),
            Keyframe(t0 + 2.9, w_grasp, R, wr, "close"),
            Keyframe(t0 + 3.2, w_grasp, R, wr, "settle"),
            Keyframe(t0 + 4.0, w_grasp + lift, R, wr, "lift"),
            Keyframe(t0 + 5.3, w_place + lift, R, wr, "transport"),
            Keyframe(t0 + 6.1, w_place, R, wr, "lower"),
            Keyframe(t0 + 6.6, w_place, R, o, "release"),
            Keyframe(t0 + 7.0, w_place - 0.05 * u, R, o, "withdraw"),
            Keyframe(t0 + 7.6, w_place - 0.08 * u + 0.06 * up, R, POSTURES["relaxed"], "retract")]


def _lin(a, b, w):
    return (1 - w) * np.asarray(a) + w * np.asarray(b)


def yaw_of(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def tilt_of(T: np.ndarray) -> float:
    """Angle (rad) between the object's z axis and world up."""
    return float(np.arccos(np.clip(T[2, 2], -1.0, 1.0)))


# ------------------------------------------------------------------------ mustard
class Mustard(Task):
    """Pick the mustard bottle and place it on the plate.
    Randomisation: bottle in a 10×10 cm square, ±30° yaw."""

    name = "mustard"
    natural_duration_s = 7.6

    def setup(self, rng, zt):
        bottle = O.mustard_bottle(rng)
        xy = np.array([0.08, 0.27]) + rng.uniform(-0.05, 0.05, 2)
        bottle.T_world_obj = pose([xy[0], xy[1], zt], rng.uniform(-np.pi / 6, np.pi / 6))
        plate = O.plate()
        pxy = np.array([-0.16, 0.33]) + rng.uniform(-0.015, 0.015, 2)
        plate.T_world_obj = pose([pxy[0], pxy[1], zt], rng.uniform(-np.pi, np.pi))
        r = bottle.parts[0].size[0]
        h = 2 * bottle.parts[0].size[1]
        return TaskSetup([bottle, plate], "mustard",
                         dict(bottle_xy=xy, plate_xy=pxy, radius=r, height=h, plate_top=zt + 0.008))

    def plan(self, st, zt, s):
        t = st.targets
        kf = side_pick_place(t["bottle_xy"], zt + 0.07, t["radius"], t["plate_xy"],
                             t["plate_top"] - zt + 0.004, zt, s)
        return WristPlan(kf)

    def success(self, st, rec):
        Tb = rec.object_poses["mustard"]
        Tp = rec.object_poses["plate"]
        final = Tb[-1]
        lifted = float(np.max(Tb[:, 2, 3]) - Tb[0, 2, 3])
        d_xy = float(np.linalg.norm(final[:2, 3] - Tp[-1][:2, 3]))
        dz = float(final[2, 3] - st.targets["plate_top"])
        crit = dict(lifted_m=lifted, final_dist_to_plate_m=d_xy, final_height_above_plate_m=dz,
                    final_tilt_rad=tilt_of(final),
                    released=bool(not rec.human_contact["mustard"][-1]))
        ok = (lifted > 0.05 and d_xy < 0.07 and -0.01 < dz < 0.02 and crit["final_tilt_rad"] < 0.35
              and crit["released"])
        return {"success": bool(ok), "criteria": crit,
                "rule": "bottle lifted > 5 cm, ends upright (tilt < 20°) on the plate (centre within 7 cm), released"}


TASK_REGISTRY: dict[str, Task] = {"mustard": Mustard()}


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; expected one of {', '.join(TASKS)}")
    if name not in TASK_REGISTRY:
        raise NotImplementedError(f"task {name!r} is not implemented yet")
    return TASK_REGISTRY[name]
