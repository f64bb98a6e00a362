"""Previews of a synthetic episode: a contact sheet (PNG) and a short side-by-side video
(RGB with the tracked hand skeleton | metric depth | ground-truth masks).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from engine.episode import read_episode
from engine.episode.draw import SKELETON, draw_skeleton  # noqa: F401 (re-exported)
from engine.episode.video import PreviewWriter

OBJECT_COLORS = np.array([[0, 0, 0], [255, 80, 80], [80, 200, 255], [255, 220, 60],
                          [120, 255, 120], [220, 120, 255], [255, 160, 60]], np.uint8)


def depth_colormap(depth_m: np.ndarray, near=0.2, far=1.6) -> np.ndarray:
    d = np.clip((depth_m - near) / (far - near), 0, 1)
    d[depth_m <= 0] = 1
    return cv2.cvtColor(cv2.applyColorMap((255 * (1 - d)).astype(np.uint8), cv2.COLORMAP_TURBO),
                        cv2.COLOR_BGR2RGB)


def mask_overlay(rgb: np.ndarray, human: np.ndarray, labels: np.ndarray) -> np.ndarray:
    out = rgb.astype(np.float32) * 0.45
    col = OBJECT_COLORS[np.clip(labels, 0, len(OBJECT_COLORS) - 1)].astype(np.float32)
    obj = labels > 0
    out[obj] += 0.55 * col[obj]
    out[human] = out[human] * 0.3 + np.array([255, 140, 200]) * 0.7
    return out.clip(0, 255).astype(np.uint8)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    s = img.shape[1] / 640
    cv2.putText(img, text, (6, int(22 * s) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * s + 0.2,
                (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (6, int(22 * s) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * s + 0.2,
                (255, 255, 255), 1, cv2.LINE_AA)
    return img


def write_preview(out_dir: Path, frames: list, tracks, T_world_cam: np.ndarray, K: np.ndarray,
                  plan, success: dict, cfg) -> dict:
    """Write ``preview/contact_sheet.png`` and ``preview/preview.mp4``; returns their paths."""
    pdir = Path(out_dir) / "preview"
    pdir.mkdir(exist_ok=True)
    slot = int(np.argmax(tracks.confidence.max(axis=0)))
    tiles = []
    fps = cfg.fps
    for k, rgb, human in frames:
        img = rgb.copy()
        cnts, _ = cv2.findContours(human.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, cnts, -1, (255, 60, 200), max(1, img.shape[1] // 400))
        draw_skeleton(img, tracks.keypoints[k, slot], T_world_cam[k], K)
        tiles.append(_label(img, f"t={k / fps:.1f}s  {plan.phase(k / fps)}"))
    cols = 4 if len(tiles) >= 8 else max(1, min(3, len(tiles)))
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i:i + cols], axis=1) for i in range(0, len(tiles), cols)]
    sheet = np.concatenate(rows, axis=0)
    bar = np.full((40, sheet.shape[1], 3), 30, np.uint8)
    verdict = "human succeeded" if success["success"] else "human FAILED"
    cv2.putText(bar, f"{Path(out_dir).name}: {verdict}  ({success['rule']})"[:160], (8, 27),
                cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    sheet = np.concatenate([bar, sheet], axis=0)
    sheet_path = pdir / "contact_sheet.png"
    cv2.imwrite(str(sheet_path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))

    # side-by-side video read back from the written episode (also proves it is readable)
    ep = read_episode(out_dir, validate=False)
    pw = cfg.preview_video_width
    ph = int(round(pw * cfg.height / cfg.width / 2)) * 2
    video_path = pdir / "preview.mp4"
    with PreviewWriter(video_path, fps, 3 * pw, ph) as vw:
        for k, rgb in enumerate(ep.rgb_frames()):
            a = draw_skeleton(rgb.copy(), tracks.keypoints[k, slot], T_world_cam[k], K)
            depth = ep.depth(k)
            b = depth_colormap(depth) if depth is not None else np.zeros_like(rgb)
            c = mask_overlay(rgb, ep.gt_human_mask(k), ep.gt_object_labels(k))
            panel = [cv2.resize(x, (pw, ph), interpolation=cv2.INTER_AREA) for x in (a, b, c)]
            _label(panel[0], f"RGB + tracked hand  t={k / fps:.1f}s")
            _label(panel[1], "depth")
            _label(panel[2], "gt masks")
            vw.write(np.concatenate(panel, axis=1))
    ep.close()
    return {"contact_sheet": str(sheet_path), "video": str(video_path)}
