"""Render the XHand variants for docs/robots.md: open (left half) and half-closed (right half).

Writes ``docs/images/xhand_{right,left,bimanual}.png`` (640×360 each). Offscreen MuJoCo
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


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for variant in ("right", "left", "bimanual"):
        img = render_variant(variant)
        path = OUT / f"xhand_{variant}.png"
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print(f"{path}  {path.stat().st_size / 1024:.0f} KB")


if __name__ == "__main__":
    main()
