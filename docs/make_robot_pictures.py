"""Render the robot hands for docs/robots.md: open (left half) and half-closed (right half).

Writes ``docs/images/xhand_{right,left,bimanual}.png`` and ``docs/images/leap_right.png``
(640×360 each). Offscreen MuJoCo
(EGL when there is no display), shadows off, 3/4 view from the palm side with the hands
upright (fingers up, palms toward the viewer).

    .venv/bin/python docs/make_robot_pictures.py
"""

from __future__ import annotations

import os
from pathlib import Path

if not os.environ.get("DISPLAY"):  # before mujoco is imported (as `import engine` does)
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from engine.robots.xhand import (
    HALF_CLOSED_POSE,
    OPEN_POSE,
    finger_joint_names,
    wrist_joint_names,
    xhand_spec,
)

OUT = Path(__file__).resolve().parent / "images"
WIDTH, HEIGHT = 640, 360
# Hands upright: pitch −π/2 turns the fingers (+x) to world +z and the palm to world +x.
UPRIGHT_RPY = (0.0, -np.pi / 2, 0.0)


def _pose(model: mujoco.MjModel, data: mujoco.MjData, prefixes, fingers) -> None:
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for p in prefixes:
        for name, v in zip(wrist_joint_names(p)[3:], UPRIGHT_RPY):
            data.joint(name).qpos[0] = v
        for name, v in zip(finger_joint_names(p), fingers):
            data.joint(name).qpos[0] = v
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)


def render_variant(variant: str) -> np.ndarray:
    """Side-by-side open | half-closed RGB image (HEIGHT, WIDTH, 3) uint8."""
    model = xhand_spec(variant).compile()
    data = mujoco.MjData(model)
    prefixes = ["left_", "right_"] if variant == "bimanual" else [variant + "_"]
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    if variant == "bimanual":
        cam.lookat[:] = (0.0, 0.0, 0.39)
        cam.distance, cam.azimuth, cam.elevation = 0.78, 205.0, -14.0
    else:
        cam.lookat[:] = (0.0, 0.0, 0.39)
        cam.distance = 0.42
        cam.azimuth = 240.0 if variant == "right" else 120.0  # from the thumb side
        cam.elevation = -22.0
    opt = mujoco.MjvOption()
    halves = []
    with mujoco.Renderer(model, HEIGHT, WIDTH // 2) as renderer:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        for fingers in (OPEN_POSE, HALF_CLOSED_POSE):
            _pose(model, data, prefixes, fingers)
            renderer.update_scene(data, cam, opt)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            halves.append(renderer.render().copy())
    img = np.concatenate(halves, axis=1)
    img[:, WIDTH // 2 - 1: WIDTH // 2 + 1] = 255  # divider
    return img


def render_embodiment(name: str, side: str = "right") -> np.ndarray:
    """Open | half-closed picture of any registered hand (``engine.robots``), upright."""
    from engine.robots import get_robot
    robot = get_robot(name)
    spec = xhand_spec(side)  # the same floor, light and camera settings as the XHand's
    for b in list(spec.worldbody.bodies):  # ... without the XHand itself
        spec.delete(b)
    for a in list(spec.actuators):
        spec.delete(a)
    for k in list(spec.keys):
        spec.delete(k)
    robot.build(spec, side, pos=(0.0, 0.0, 0.3), gravcomp=True)
    model = spec.compile()
    data = mujoco.MjData(model)
    f = robot.group("fingers")
    closed = np.clip(0.55 * robot.upper[f], robot.lower[f], robot.upper[f])
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (0.0, 0.0, 0.41)
    cam.distance, cam.azimuth, cam.elevation = 0.5, 240.0 if side == "right" else 120.0, -22.0
    halves = []
    with mujoco.Renderer(model, HEIGHT, WIDTH // 2) as renderer:
        for fingers in (robot.open_q, closed):
            q = np.zeros(model.nq)
            q[:3] = (0.0, 0.0, 0.3)
            q[3:6] = UPRIGHT_RPY
            q[f] = fingers
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            renderer.update_scene(data, cam)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            halves.append(renderer.render().copy())
    img = np.concatenate(halves, axis=1)
    img[:, WIDTH // 2 - 1: WIDTH // 2 + 1] = 255
    return img


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    img = render_embodiment("leap")
    path = OUT / "leap_right.png"
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"{path}  {path.stat().st_size / 1024:.0f} KB")
    for variant in ("right", "left", "bimanual"):
        img = render_variant(variant)
        path = OUT / f"xhand_{variant}.png"
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print(f"{path}  {path.stat().st_size / 1024:.0f} KB")


if __name__ == "__main__":
    main()
