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


def power_grasp(c, R: np.ndarray, radius: float, hand_scale: float, press_m: float = 0.003):
    """Wrist position of a right-hand power (cylindrical) grasp with hand orientation R:
    the cylinder axis runs along the hand's y axis through ``c`` (world, m), lying across
    the distal palm and the proximal phalanges, pressed ``press_m`` into the palm."""
    s = hand_scale
    axis_local = np.array([0.092 * s, 0.004 * s, -(0.0155 * s + radius - press_m)])
    return np.asarray(c, float) - R @ axis_local


def side_R(approach_xy) -> np.ndarray:
    """Hand orientation for a side grasp of a vertical cylinder: palm toward the object
    along the horizontal ``approach_xy`` (hand → object), fingers horizontal, thumb up."""
    u = np.array([approach_xy[0], approach_xy[1], 0.0])
    u /= np.linalg.norm(u)
    return frame_from_axes(np.cross(UP, -u), -u)


def top_R(fingers_xy) -> np.ndarray:
    """Hand orientation for a grasp from above: palm down, fingers along ``fingers_xy``."""
    return frame_from_axes([fingers_xy[0], fingers_xy[1], 0.0], UP)


def side_pick(obj_xy, z_grasp, radius, zt, s, approach=(-1.0, 0.35), t0=0.0,
              start=None) -> tuple[list, np.ndarray, np.ndarray]:
    """Keyframes: reach above-beside a vertical object, descend, slide the palm onto it,
    wrap and lift 13 cm. Returns (keyframes, lifted wrist position, R)."""
    u = np.array([approach[0], approach[1], 0.0])
    u /= np.linalg.norm(u)
    R = side_R(u)
    w_grasp = power_grasp([obj_xy[0], obj_xy[1], z_grasp], R, radius, s)
    w_side = w_grasp - 0.035 * u
    p0, R0 = rest_pose(zt) if start is None else start
    o, wr = POSTURES["open"], POSTURES["wrap"]
    kf = [Keyframe(t0 + 0.0, p0, R0, POSTURES["relaxed"], "rest"),
          Keyframe(t0 + 1.2, w_side + 0.12 * UP, R, o, "reach"),
          Keyframe(t0 + 1.8, w_side, R, o, "descend"),
          Keyframe(t0 + 2.3, w_grasp, R, o, "approach"),
          Keyframe(t0 + 2.9, w_grasp, R, wr, "close"),
          Keyframe(t0 + 3.2, w_grasp, R, wr, "settle"),
          Keyframe(t0 + 4.0, w_grasp + 0.13 * UP, R, wr, "lift")]
    return kf, w_grasp + 0.13 * UP, R


def lifted_feedback(kf: list, obj_name: str, T_world_obj0: np.ndarray, lift_m: float) -> tuple:
    """Feedback entry at the end of the lift: where the object origin should be."""
    return (kf[-1].t, obj_name, T_world_obj0[:3, 3] + lift_m * UP)


def top_pick(c, fingers_xy, radius, zt, s, t0=0.0, start=None, lift_m=0.13,
             rest_posture="relaxed"):
    """Keyframes: reach above an object, descend, wrap a horizontal cylinder-like part
    (axis across the fingers) at ``c`` and lift. Returns (keyframes, lifted wrist, R)."""
    R = top_R(fingers_xy)
    w_grasp = power_grasp(c, R, radius, s)
    p0, R0 = rest_pose(zt) if start is None else start
    o, wr = POSTURES["open"], POSTURES["wrap"]
    kf = [Keyframe(t0 + 0.0, p0, R0, POSTURES[rest_posture], "rest"),
          Keyframe(t0 + 1.2, w_grasp + 0.10 * UP, R, o, "reach"),
          Keyframe(t0 + 2.0, w_grasp, R, o, "descend"),
          Keyframe(t0 + 2.6, w_grasp, R, wr, "close"),
          Keyframe(t0 + 2.9, w_grasp, R, wr, "settle"),
          Keyframe(t0 + 3.7, w_grasp + lift_m * UP, R, wr, "lift")]
    return kf, w_grasp + lift_m * UP, R


def place_and_retract(kf: list, w_above: np.ndarray, R: np.ndarray, t: float,
                      lower_m: float, back_xy=(0.3, -0.9)) -> list:
    """Append: lower by ``lower_m``, open, withdraw (along ``back_xy``, or straight up when
    None) and rise."""
    o = POSTURES["open"]
    if back_xy is None:
        back = np.zeros(3)
    else:
        back = np.array([back_xy[0], back_xy[1], 0.0])
        back /= np.linalg.norm(back)
    w_low = w_above - lower_m * UP
    return kf + [Keyframe(t + 0.8, w_low, R, POSTURES["wrap"], "lower"),
                 Keyframe(t + 1.3, w_low, R, o, "release"),
                 Keyframe(t + 1.7, w_low + 0.04 * back + 0.02 * UP, R, o, "withdraw"),
                 Keyframe(t + 2.3, w_low + 0.08 * back + 0.08 * UP, R, POSTURES["relaxed"], "retract")]


def transform_about(R_delta: np.ndarray, pivot: np.ndarray, pos: np.ndarray, R: np.ndarray):
    """Rotate a pose (pos, R) by R_delta about the world point ``pivot``."""
    return pivot + R_delta @ (pos - pivot), R_delta @ R


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector a to unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    n = np.linalg.norm(axis)
    if n < 1e-9:
        return np.eye(3)
    return Rotation.from_rotvec(axis / n * np.arctan2(n, a.dot(b))).as_matrix()


def yaw_of(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def tilt_of(T: np.ndarray) -> float:
    """Angle (rad) between the object's z axis and world up."""
    return float(np.arccos(np.clip(T[2, 2], -1.0, 1.0)))


# ------------------------------------------------------------------------ mustard
class Mustard(Task):
    """Pick the mustard bottle and place it on the plate.
    Randomisation: bottle in a 10×10 cm square, ±30 deg yaw."""

    name = "mustard"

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
        kf, w_up, R = side_pick(t["bottle_xy"], zt + 0.07, t["radius"], zt, s)
        dxy = np.append(t["plate_xy"] - t["bottle_xy"], 0.0)
        w_over = w_up + dxy + (t["plate_top"] - zt + 0.004) * UP
        kf.append(Keyframe(5.3, w_over, R, POSTURES["wrap"], "transport"))
        fb = (4.0, "mustard", st.objects[0].T_world_obj[:3, 3] + 0.13 * UP)
        kf = place_and_retract(kf, w_over, R, 5.3, 0.13)
        return WristPlan(kf, [fb])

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
                "rule": "bottle lifted > 5 cm, ends upright (tilt < 20 deg) on the plate (centre within 7 cm), released"}


class Drawer(Task):
    """Open the drawer by its handle, then put the cube inside.
    Randomisation: cube in a 10×10 cm square, ±30 deg yaw."""

    name = "drawer"
    open_m = 0.15

    def setup(self, rng, zt):
        cab_xy = np.array([-0.16, 0.42]) + rng.uniform(-0.01, 0.01, 2)
        cab = O.cabinet()
        cab.T_world_obj = pose([cab_xy[0], cab_xy[1], zt])
        drw = O.drawer()
        drw.T_world_obj = pose([cab_xy[0], cab_xy[1], zt])
        cube = O.cube()
        xy = np.array([0.17, 0.20]) + rng.uniform(-0.05, 0.05, 2)
        cube.T_world_obj = pose([xy[0], xy[1], zt], rng.uniform(-np.pi / 6, np.pi / 6))
        handle = drw.parts[5]
        return TaskSetup([cab, drw, cube], "cube",
                         dict(cab_xy=cab_xy, cube_xy=xy, cube_yaw=yaw_of(cube.T_world_obj),
                              handle=np.array(handle.pos) + np.array([cab_xy[0], cab_xy[1], zt]),
                              handle_r=handle.size[0], edge=0.05))

    def plan(self, st, zt, s):
        t = st.targets
        up = UP
        o, hook = POSTURES["open"], POSTURES["hook"]
        # 1) hook the bar: palm down, fingers toward the cabinet, bar under the middle phalanges
        R = top_R([0.0, 1.0])
        bar = t["handle"]
        w_hook = bar - R @ np.array([0.125 * s, 0.0, -0.004 * s])
        p0, R0 = rest_pose(zt)
        kf = [Keyframe(0.0, p0, R0, POSTURES["relaxed"], "rest"),
              Keyframe(1.2, w_hook + 0.08 * up, R, o, "reach"),
              Keyframe(1.9, w_hook, R, o, "descend"),
              Keyframe(2.4, w_hook, R, hook, "hook"),
              Keyframe(3.6, w_hook - np.array([0, self.open_m, 0]), R, hook, "pull"),
              # slide the hooked fingers up and out of the gap instead of pushing the panel
              Keyframe(4.0, w_hook - np.array([0, self.open_m, -0.05]), R, POSTURES["unhook"], "unhook"),
              Keyframe(4.4, w_hook - np.array([0, self.open_m + 0.03, -0.08]), R, o, "leave")]
        # 2) pick the cube from above, fingers across a face (the face most facing forward)
        yaw = t["cube_yaw"]
        f = np.array([np.cos(yaw + np.pi / 2), np.sin(yaw + np.pi / 2)])
        c = np.array([t["cube_xy"][0], t["cube_xy"][1], zt + 0.028])
        kf2, w_up, Rc = top_pick(c, f, t["edge"] / 2, zt, s, t0=4.4,
                                 start=(kf[-1].pos, kf[-1].R), rest_posture="open")
        kf += kf2[1:]
        fb = (kf[-1].t, "cube", st.objects[2].T_world_obj[:3, 3] + 0.13 * UP)
        # 3) carry over the opened drawer and lower it in
        dst = np.array([t["cab_xy"][0] + 0.02, t["cab_xy"][1] - 0.15 - self.open_m + 0.08])
        w_over = w_up + np.append(dst - t["cube_xy"], 0.0) + 0.08 * up
        kf.append(Keyframe(9.3, w_over, Rc, POSTURES["wrap"], "transport"))
        # lower until the cube is 1.5 cm above the tray floor, then let it drop
        kf = place_and_retract(kf, w_over, Rc, 9.3, 0.13 + 0.08 - 0.022 - 0.015, back_xy=None)
        return WristPlan(kf, [fb])

    def success(self, st, rec):
        Tc = rec.object_poses["cube"]
        Td = rec.object_poses["drawer"]
        opened = float(Td[0, 1, 3] - Td[-1, 1, 3])
        cube_in_drawer = np.linalg.inv(Td[-1]) @ Tc[-1]
        p = cube_in_drawer[:3, 3]
        inside = bool(abs(p[0]) < 0.125 and -0.13 < p[1] < 0.13 and p[2] < 0.06)
        crit = dict(drawer_opened_m=opened, cube_in_drawer_frame_m=[float(v) for v in p],
                    cube_lifted_m=float(np.max(Tc[:, 2, 3]) - Tc[0, 2, 3]),
                    released=bool(not rec.human_contact["cube"][-1]))
        ok = opened > 0.08 and inside and crit["released"]
        return {"success": bool(ok), "criteria": crit,
                "rule": "drawer opened > 8 cm and the cube ends inside the drawer, released"}


class Hammer(Task):
    """Lift the hammer from its holder and strike the nail.
    Randomisation: hammer ±5 cm lateral, nail ±5 cm."""

    name = "hammer"
    contact_pairs = (("hammer", "nail"),)

    def setup(self, rng, zt):
        ham = O.hammer(rng)
        L = ham.parts[0].size[0] * 2
        hold = O.hammer_holder(L)
        # holder along world x with the butt end at +x; the hammer head points to −x
        bx = 0.22 + rng.uniform(-0.05, 0.05)
        by = 0.24
        hold.T_world_obj = pose([bx, by, zt], np.pi)
        ham.T_world_obj = pose([bx, by, zt + 0.048 + 0.0155], np.pi)
        board = O.nail_board()
        nxy = np.array([-0.12, 0.36]) + rng.uniform(-0.05, 0.05, 2)
        board.T_world_obj = pose([nxy[0], nxy[1], zt])
        nail = O.nail()
        nail.T_world_obj = pose([nxy[0], nxy[1], zt + 0.040 + 0.008])
        return TaskSetup([ham, hold, board, nail], "hammer",
                         dict(butt_xy=np.array([bx, by]), length=L, nail_xy=nxy,
                              nail_top=zt + 0.048 + 0.033, handle_r=ham.parts[0].size[2],
                              handle_z=zt + 0.048 + 0.0155, head_half=0.05))

    def plan(self, st, zt, s):
        t = st.targets
        grip_s = 0.10  # grasp point from the butt along the handle (m)
        c = np.array([t["butt_xy"][0] - grip_s, t["butt_xy"][1], t["handle_z"]])
        kf, w_up, R = top_pick(c, [0.0, 1.0], t["handle_r"], zt, s, lift_m=0.16)
        head_local = np.array([t["length"] + 0.012, 0.0, -t["head_half"]])
        T0 = st.objects[0].T_world_obj
        fb = (kf[-1].t, "hammer", (T0 @ np.append(head_local, 1))[:3] + 0.16 * UP, head_local)
        # while held, the head centre keeps a fixed offset from the wrist (R is constant)
        head = c + np.array([-(t["length"] + 0.012 - grip_s), 0.0, 0.0])
        head_rel = head - power_grasp(c, R, t["handle_r"], s)
        nail_top = np.array([t["nail_xy"][0], t["nail_xy"][1], t["nail_top"]])
        w_above = nail_top + (t["head_half"] + 0.08) * UP - head_rel
        w_hit = nail_top + (t["head_half"] - 0.012) * UP - head_rel  # aims 12 mm into the nail
        wr = POSTURES["wrap"]
        kf += [Keyframe(5.0, w_above, R, wr, "move over nail"),
               Keyframe(5.5, w_above, R, wr, "aim"),
               Keyframe(5.75, w_hit, R, wr, "strike"),
               Keyframe(6.2, w_above, R, wr, "raise"),
               Keyframe(6.7, w_above, R, wr, "aim"),
               Keyframe(6.95, w_hit, R, wr, "strike"),
               Keyframe(7.5, w_above, R, wr, "raise"),
               Keyframe(8.4, w_above + np.array([0.06, -0.08, 0.02]), R, wr, "hold")]
        return WristPlan(kf, [fb])

    def success(self, st, rec):
        Th = rec.object_poses["hammer"]
        lift = Th[:, 2, 3] - Th[0, 2, 3]
        lifted_from_holder = bool(np.max(lift) > 0.05)
        strike = rec.pair_contact["hammer|nail"] & (lift > 0.01)
        Tn = rec.object_poses["nail"]
        crit = dict(max_lift_m=float(np.max(lift)), strikes=int(np.sum(np.diff(strike.astype(int)) == 1)),
                    nail_driven_m=float(Tn[0, 2, 3] - Tn[-1, 2, 3]),
                    still_held=bool(rec.human_contact["hammer"][-1]))
        ok = lifted_from_holder and crit["strikes"] >= 1
        return {"success": bool(ok), "criteria": crit,
                "rule": "hammer lifted > 5 cm from the holder and its head strikes the nail"}


class Flower(Task):
    """Pick up the water bottle and aim it at the flower pot.
    Randomisation: bottle in a 10×10 cm square, ±30 deg yaw; pot ±5 cm, any rotation."""

    name = "flower"

    def setup(self, rng, zt):
        b = O.water_bottle(rng)
        xy = np.array([0.12, 0.24]) + rng.uniform(-0.05, 0.05, 2)
        b.T_world_obj = pose([xy[0], xy[1], zt], rng.uniform(-np.pi / 6, np.pi / 6))
        pot = O.flower_pot()
        pxy = np.array([-0.18, 0.36]) + rng.uniform(-0.05, 0.05, 2)
        pot.T_world_obj = pose([pxy[0], pxy[1], zt], rng.uniform(-np.pi, np.pi))
        return TaskSetup([b, pot], "bottle", dict(bottle_xy=xy, pot_xy=pxy, radius=b.parts[0].size[0],
                                                  height=2 * b.parts[0].size[1]))

    def plan(self, st, zt, s):
        t = st.targets
        zg = zt + 0.07
        kf, w_up, R = side_pick(t["bottle_xy"], zg, t["radius"], zt, s)
        fb = (kf[-1].t, "bottle", st.objects[0].T_world_obj[:3, 3] + 0.13 * UP)
        # carry the bottle to the right of the pot, 20 cm up, then tilt its top toward the pot
        hold_xy = t["pot_xy"] + np.array([0.17, -0.06])
        w_hold = w_up + np.append(hold_xy - t["bottle_xy"], 0.0) + 0.05 * UP
        # the grasp point on the bottle axis, held at a fixed offset from the wrist
        center = w_hold - power_grasp(np.zeros(3), R, t["radius"], s)
        aim = np.append(t["pot_xy"] - hold_xy, 0.0)
        aim /= np.linalg.norm(aim)
        aim = aim * np.cos(np.radians(12)) - UP * np.sin(np.radians(12))
        Rd = rotation_between(UP, aim)
        w_aim, R_aim = transform_about(Rd, center, w_hold, R)
        wr = POSTURES["wrap"]
        kf += [Keyframe(5.2, w_hold, R, wr, "carry"),
               Keyframe(6.4, w_aim, R_aim, wr, "aim"),
               Keyframe(7.6, w_aim, R_aim, wr, "hold")]
        return WristPlan(kf, [fb])

    def success(self, st, rec):
        Tb = rec.object_poses["bottle"]
        Tp = rec.object_poses["pot"]
        lifted = float(np.max(Tb[:, 2, 3]) - Tb[0, 2, 3])
        axis = Tb[-1][:3, 2]
        to_pot = Tp[-1][:3, 3] - Tb[-1][:3, 3]
        ang_h = float(np.degrees(np.arccos(np.clip(
            axis[:2].dot(to_pot[:2]) / (np.linalg.norm(axis[:2]) * np.linalg.norm(to_pot[:2]) + 1e-9), -1, 1))))
        tilt = float(np.degrees(tilt_of(Tb[-1])))
        crit = dict(lifted_m=lifted, aim_error_deg=ang_h, tilt_deg=tilt,
                    distance_to_pot_m=float(np.linalg.norm(to_pot[:2])),
                    held=bool(rec.human_contact["bottle"][-1]))
        ok = lifted > 0.05 and ang_h < 30 and tilt > 45 and crit["distance_to_pot_m"] < 0.3 and crit["held"]
        return {"success": bool(ok), "criteria": crit,
                "rule": "bottle lifted > 5 cm and finally held tilted > 45 deg with its top aimed "
                        "(within 30 deg) at the pot, within 30 cm of it"}


TASK_REGISTRY: dict[str, Task] = {"mustard": Mustard(), "drawer": Drawer(), "hammer": Hammer(),
                                  "flower": Flower()}



def get_task(name: str) -> Task:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; expected one of {', '.join(TASKS)}")
    if name not in TASK_REGISTRY:
        raise NotImplementedError(f"task {name!r} is not implemented yet")
    return TASK_REGISTRY[name]
