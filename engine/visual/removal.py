"""Human removal: the arm/hand mask, dilated, filled by an inpainter backend.

Model-free default (``propagate``): what the hand hides at frame t is looked up in other
frames where it was visible, in two layers.

* Objects (the twin's meshes at the twin's poses, rendered without the hand: which object
  is under each hand pixel and at what depth): a surface point of object k at t is moved
  by the object's own motion into source s (``T_world_obj[s] · T_world_obj[t]⁻¹``) and its
  colour sampled there — nearest sources in time first (shading changes as it turns).
* Static background: the source's unmasked, non-object pixels with valid depth are lifted
  to 3-D (``T_world_cam[s]``) and splatted into t with a z-buffer (the depth under the
  hand); sources are the nearest frames, then those whose own hand mask covers least of
  t's hole.

Either way the colour is sampled back from s at the reprojected sub-pixel location
(bilinear), only where s's own depth agrees (nothing in front in s), s's hand mask is clear
and s sees the same object (or none). Pixels no source covers are filled by OpenCV
inpainting (Telea). ``opencv`` skips the propagation. A learned inpainter plugs in through
:func:`register_inpainter` (or a ``module:callable`` name in ``visual.inpainter``) and
receives the same :class:`RemovalInput`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable, Protocol

import cv2
import numpy as np

from engine.config.models import VisualConfig

Progress = Callable[[int, int, str], None]


@dataclass
class RemovalInput:
    """Everything an inpainter may use. Shapes: N frames of H x W."""

    rgb: np.ndarray  # [N,H,W,3] uint8
    mask: np.ndarray  # [N,H,W] bool, the (already dilated) pixels to fill
    depth: np.ndarray | None  # [N,H,W] float32 z-depth m (0 invalid), or None
    K: np.ndarray  # 3x3 pixels
    T_world_cam: np.ndarray  # [N,4,4] OpenCV camera → world
    objects: "ObjectLayer | None" = None  # the twin's objects rendered at their poses


@dataclass
class ObjectLayer:
    """The twin's objects seen through the episode camera (no hand in front):
    per pixel which object (−1 none) and its depth, and the objects' poses."""

    ids: np.ndarray  # [N,H,W] int8
    depth: np.ndarray  # [N,H,W] float32 m
    T_world_obj: np.ndarray  # [K,N,4,4]
    names: list[str]

    @property
    def count(self) -> int:
        return len(self.names)


class Inpainter(Protocol):
    """Fills ``inp.mask`` in every frame; returns [N,H,W,3] uint8."""

    def __call__(self, inp: RemovalInput, cfg: VisualConfig,
                 progress: Progress | None = None) -> np.ndarray: ...


_REGISTRY: dict[str, Inpainter] = {}


def register_inpainter(name: str, fn: Inpainter) -> None:
    """Make ``fn`` selectable as ``visual.inpainter: <name>``."""
    _REGISTRY[name] = fn


def get_inpainter(name: str) -> Inpainter:
    """The registered inpainter ``name`` or, for ``module:callable``, that callable."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    if ":" in name:
        mod, attr = name.split(":", 1)
        try:
            return getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as e:
            raise ValueError(f"visual.inpainter {name!r}: cannot import ({e})") from e
    raise ValueError(f"visual.inpainter {name!r}: unknown; registered: "
                     f"{', '.join(sorted(_REGISTRY))}, or give module:callable")


def dilate(mask: np.ndarray, px: int) -> np.ndarray:
    """Grow [N,H,W] or [H,W] bool masks by ``px`` pixels (elliptic element)."""
    if px <= 0:
        return mask.astype(bool)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    m = np.ascontiguousarray(mask, np.uint8)
    if m.ndim == 2:
        return cv2.dilate(m, k).astype(bool)
    return np.stack([cv2.dilate(x, k) for x in m]).astype(bool)


def _opencv_fill(img: np.ndarray, hole: np.ndarray, cfg: VisualConfig) -> np.ndarray:
    if not hole.any():
        return img
    flag = cv2.INPAINT_TELEA if cfg.opencv_method == "telea" else cv2.INPAINT_NS
    bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    out = cv2.inpaint(bgr, hole.astype(np.uint8), cfg.opencv_radius_px, flag)
    return cv2.cvtColor(out, cv2.COLOR_BGR2RGB)


def opencv_inpainter(inp: RemovalInput, cfg: VisualConfig,
                     progress: Progress | None = None) -> np.ndarray:
    """OpenCV inpainting of every frame on its own (no temporal information)."""
    out = np.empty_like(inp.rgb)
    for t in range(len(inp.rgb)):
        out[t] = _opencv_fill(inp.rgb[t], inp.mask[t], cfg)
        if progress and (t % 20 == 0 or t == len(inp.rgb) - 1):
            progress(t + 1, len(inp.rgb), "inpaint")
    return out


def source_order(t: int, n: int, k: int, max_offset: int) -> list[int]:
    """Up to ``k`` source frames for frame t: offsets 1, 2, 4, 8, ... frames, both sides
    alternately (nearest in time first), within ``max_offset`` frames."""
    out, step = [], 1
    while len(out) < k and step <= max_offset:
        for s in (t - step, t + step):
            if 0 <= s < n and len(out) < k:
                out.append(s)
        step *= 2
    return out


def _ranked_sources(t: int, n: int, n_src: int, max_offset: int, samples: int,
                    hidden: Callable[[int], float], near: int = 4) -> list[int]:
    """The ``near`` nearest frames in time (:func:`source_order`), then frames sampled
    every ``n // samples``-th within ``max_offset`` ranked by ``hidden(s)`` (the fraction
    of what t needs that the hand hides in s, rounded to 0.01), nearest first on ties."""
    first = source_order(t, n, near, max_offset)
    stride = max(1, n // samples)
    cand = [s for s in range(max(0, t - max_offset), min(n, t + max_offset + 1), stride)
            if s != t and s not in first]
    cand.sort(key=lambda s: (round(hidden(s), 2), abs(s - t)))
    return (first + cand)[:n_src]


def coverage_order(t: int, mask: np.ndarray, k: int, max_offset: int,
                   near: int = 4) -> list[int]:
    """Source frames for the static background of frame t: the nearest in time, then
    frames whose own hand mask covers least of t's hole (the hand was elsewhere)."""
    hole = mask[t]
    area = max(int(hole.sum()), 1)
    return _ranked_sources(t, len(mask), k, max_offset, 32,
                           lambda s: float((mask[s] & hole).sum()) / area, near)


def object_order(t: int, k: int, mask: np.ndarray, ids: np.ndarray, n_src: int,
                 max_offset: int, near: int = 4) -> list[int]:
    """Source frames for object k at frame t: the nearest in time, then frames where the
    hand hides least of the object (an object held for a while is seen unoccluded only
    before the grasp or after the release)."""
    def hidden(s: int) -> float:
        on = ids[s] == k
        return float((on & mask[s]).sum()) / max(int(on.sum()), 1)
    return _ranked_sources(t, len(mask), n_src, max_offset, 48, hidden, near)


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Sample img [H,W,C] at continuous pixel coords (pixel centres at integers)."""
    x, y = u, v
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    H, W = img.shape[:2]
    x0c, x1c = np.clip(x0, 0, W - 1), np.clip(x0 + 1, 0, W - 1)
    y0c, y1c = np.clip(y0, 0, H - 1), np.clip(y0 + 1, 0, H - 1)
    f = img.astype(np.float32)
    return ((f[y0c, x0c] * (1 - fx) + f[y0c, x1c] * fx) * (1 - fy)
            + (f[y1c, x0c] * (1 - fx) + f[y1c, x1c] * fx) * fy)


class _Grid:
    def __init__(self, K: np.ndarray, H: int, W: int) -> None:
        self.K, self.H, self.W = K, H, W
        vv, uu = np.mgrid[0:H, 0:W]
        self.u = uu.astype(np.float32)
        self.v = vv.astype(np.float32)

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        K = self.K
        return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)

    def project(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        K = self.K
        z = p_cam[:, 2]
        zs = np.where(z > 1e-6, z, 1e-6)
        return K[0, 0] * p_cam[:, 0] / zs + K[0, 2], K[1, 1] * p_cam[:, 1] / zs + K[1, 2], z


def propagate_inpainter(inp: RemovalInput, cfg: VisualConfig,
                        progress: Progress | None = None) -> np.ndarray:
    """Background from other frames (depth + camera poses; objects moved with their twin
    poses), then OpenCV for the rest. Without depth: :func:`opencv_inpainter`."""
    if inp.depth is None:
        return opencv_inpainter(inp, cfg, progress)
    N, H, W = inp.mask.shape
    g = _Grid(np.asarray(inp.K, float), H, W)
    T_cw = np.linalg.inv(inp.T_world_cam)  # world → camera
    ob = inp.objects
    out = inp.rgb.copy()
    for t in range(N):
        hole = inp.mask[t].copy()
        if hole.any() and ob is not None:
            for k in range(ob.count):
                on = hole & (ob.ids[t] == k)
                if not on.any():
                    continue
                for s in object_order(t, k, inp.mask, ob.ids, cfg.propagate_sources,
                                      cfg.propagate_max_offset):
                    if not on.any():
                        break
                    _fill_object(t, s, k, on, inp, g, T_cw, out[t], cfg)
                hole &= ~(ob.ids[t] == k) | on  # what no source showed stays a hole
        if hole.any():
            for s in coverage_order(t, inp.mask, cfg.propagate_sources,
                                    cfg.propagate_max_offset):
                if not (hole & ((ob.ids[t] < 0) if ob is not None else True)).any():
                    break
                _fill_static(t, s, hole, inp, g, T_cw, out[t], cfg)
        out[t] = _opencv_fill(out[t], hole, cfg)
        if progress and (t % 20 == 0 or t == N - 1):
            progress(t + 1, N, "inpaint")
    return out


def _sample_back(t: int, s: int, tgt: np.ndarray, zq: np.ndarray, T_st: np.ndarray,
                 inp: RemovalInput, g: _Grid, dst: np.ndarray, hole: np.ndarray,
                 cfg: VisualConfig, obj: int | None) -> None:
    """Target pixels ``tgt`` (bool [H,W]) with depth ``zq`` at t; ``T_st`` maps t-camera
    points to s-camera points. Where s sees the same surface (depth agrees, s's mask
    clear, and the same object or no object) its colour is copied (bilinear)."""
    ds, ms = inp.depth[s], inp.mask[s]
    q_t = g.rays(g.u[tgt], g.v[tgt]) * zq[:, None]
    q_s = q_t @ T_st[:3, :3].T + T_st[:3, 3]
    us, vs, zs = g.project(q_s)
    inside = (zs > 1e-3) & (us >= 0) & (us <= g.W - 1) & (vs >= 0) & (vs <= g.H - 1)
    ius = np.clip(np.rint(us).astype(int), 0, g.W - 1)
    ivs = np.clip(np.rint(vs).astype(int), 0, g.H - 1)
    good = inside & (np.abs(ds[ivs, ius] - zs) <= cfg.depth_tolerance_m + 0.01 * zs)
    good &= ~ms[ivs, ius]
    if inp.objects is not None:
        ids_s = inp.objects.ids[s][ivs, ius]
        good &= (ids_s == obj) if obj is not None else (ids_s < 0)
    if not good.any():
        return
    col = _bilinear(inp.rgb[s], us[good], vs[good])
    ys, xs = np.nonzero(tgt)
    ys, xs = ys[good], xs[good]
    dst[ys, xs] = np.clip(col + 0.5, 0, 255).astype(np.uint8)
    hole[ys, xs] = False


def _fill_object(t: int, s: int, k: int, hole: np.ndarray, inp: RemovalInput, g: _Grid,
                 T_cw: np.ndarray, dst: np.ndarray, cfg: VisualConfig) -> None:
    """Object k's surface under the hand at t (depth from its twin render) looked up in s,
    moved by the object's own motion T_world_obj[s] · T_world_obj[t]⁻¹."""
    ob = inp.objects
    T_st = (T_cw[s] @ ob.T_world_obj[k, s] @ np.linalg.inv(ob.T_world_obj[k, t])
            @ inp.T_world_cam[t])
    _sample_back(t, s, hole.copy(), ob.depth[t][hole], T_st, inp, g, dst, hole, cfg, k)


def _fill_static(t: int, s: int, hole: np.ndarray, inp: RemovalInput, g: _Grid,
                 T_cw: np.ndarray, dst: np.ndarray, cfg: VisualConfig) -> None:
    """Fill static-background ``hole`` pixels of frame t seen in source s; clears what it
    fills. The depth under the hand comes from splatting s's background (not its hand,
    not its objects) into t with a z-buffer."""
    ds, ms = inp.depth[s], inp.mask[s]
    valid = (ds > 0) & ~ms
    if inp.objects is not None:  # object pixels are filled by _fill_object
        valid &= inp.objects.ids[s] < 0
    if not valid.any():
        return
    z_s = ds[valid]
    p_s = g.rays(g.u[valid], g.v[valid]) * z_s[:, None]
    T_ts = T_cw[t] @ inp.T_world_cam[s]  # s camera → t camera
    p_t = p_s @ T_ts[:3, :3].T + T_ts[:3, 3]
    u, v, z = g.project(p_t)
    iu, iv = np.rint(u).astype(int), np.rint(v).astype(int)
    ok = (z > 1e-3) & (iu >= 0) & (iu < g.W) & (iv >= 0) & (iv < g.H)
    iu, iv, z = iu[ok], iv[ok], z[ok]
    static_hole = hole if inp.objects is None else hole & (inp.objects.ids[t] < 0)
    sel = static_hole[iv, iu]
    iu, iv, z = iu[sel], iv[sel], z[sel]
    if z.size == 0:
        return
    zbuf = np.full(g.H * g.W, np.inf, np.float32)
    np.minimum.at(zbuf, iv * g.W + iu, z.astype(np.float32))
    big = np.float32(1e6)
    zb = np.where(np.isfinite(zbuf), zbuf, big).reshape(g.H, g.W)
    # splats leave pin holes where t sees the surface more finely than s: close them with
    # the nearest depth among the 8 neighbours
    zc = cv2.erode(zb, np.ones((3, 3), np.uint8))
    zt = np.where(zb < big, zb, np.where(zc < big, zc, 0))
    tgt = static_hole & (zt > 0)
    if tgt.any():
        _sample_back(t, s, tgt, zt[tgt], np.linalg.inv(T_ts), inp, g, dst, hole, cfg, None)


register_inpainter("propagate", propagate_inpainter)
register_inpainter("opencv", opencv_inpainter)


def remove_human(inp: RemovalInput, cfg: VisualConfig,
                 progress: Progress | None = None) -> np.ndarray:
    """Run the configured inpainter over ``inp.mask``; pixels outside the mask are kept
    bit for bit whatever the backend returns."""
    out = get_inpainter(cfg.inpainter)(inp, cfg, progress)
    out = np.asarray(out, np.uint8)
    if out.shape != inp.rgb.shape:
        raise ValueError(f"inpainter {cfg.inpainter!r} returned shape {out.shape}, "
                         f"expected {inp.rgb.shape}")
    return np.where(inp.mask[..., None], out, inp.rgb)
