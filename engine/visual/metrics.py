"""Image metrics of the visual branch: PSNR / SSIM inside a region, mask IoU, and the
Fréchet distance of feature distributions (the paper's visual-fidelity metric).

Encoders for the FD (``visual.fd_encoder``):

* ``resnet18``: a ResNet-18 (torchvision's layout, written here so no torchvision is
  needed), global-average-pooled last stage, 512-d. Pretrained weights cannot be fetched
  offline, so by default it is seeded-random (``torch.manual_seed(0)``, PyTorch's default
  init): a fixed random convolutional feature, which still separates image statistics
  (measured in docs/visual.md). Point ``visual.fd_weights`` at a torchvision
  ``resnet18-*.pth`` state dict to get the paper's ImageNet features.
* ``pixels``: 16 x 12 colour thumbnails (576-d), no network at all.

VGG16 or DINOv2 plug in through :func:`register_encoder` with a callable
``frames [N,H,W,3] uint8 → features [N,D] float``.
"""

from __future__ import annotations

from typing import Callable

import cv2
import numpy as np

Encoder = Callable[[np.ndarray], np.ndarray]
_ENCODERS: dict[str, Callable[..., Encoder]] = {}


def psnr_in(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """PSNR (dB, peak 255) over the pixels of ``mask`` (pooled over all frames)."""
    m = mask.astype(bool)
    if not m.any():
        return float("nan")
    d = a.astype(np.float64)[m] - b.astype(np.float64)[m]
    mse = float((d ** 2).mean())
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0 ** 2 / mse)


def ssim_map(a: np.ndarray, b: np.ndarray, sigma: float = 1.5) -> np.ndarray:
    """Per-pixel SSIM of two [H,W,3] uint8 images on luminance (Gaussian window, the
    usual constants K1 = 0.01, K2 = 0.03, L = 255)."""
    def grey(x):
        return cv2.cvtColor(x, cv2.COLOR_RGB2GRAY).astype(np.float64)
    x, y = grey(a), grey(b)
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2

    def g(z):
        return cv2.GaussianBlur(z, (11, 11), sigma)
    mx, my = g(x), g(y)
    sxx, syy, sxy = g(x * x) - mx * mx, g(y * y) - my * my, g(x * y) - mx * my
    return ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))


def ssim_in(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """Mean SSIM over the pixels of ``mask``; a, b [N,H,W,3], mask [N,H,W]."""
    tot, n = 0.0, 0
    for t in range(len(a)):
        m = mask[t].astype(bool)
        if m.any():
            tot += float(ssim_map(a[t], b[t])[m].sum())
            n += int(m.sum())
    return tot / n if n else float("nan")


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks (pooled); 1.0 when both are empty."""
    a, b = a.astype(bool), b.astype(bool)
    u = int((a | b).sum())
    return 1.0 if u == 0 else int((a & b).sum()) / u


def frechet_distance(f1: np.ndarray, f2: np.ndarray) -> float:
    """||μ1 − μ2||² + Tr(Σ1 + Σ2 − 2 (Σ1 Σ2)^½) of two feature sets [N,D]."""
    from scipy import linalg
    mu1, mu2 = f1.mean(0), f2.mean(0)
    s1 = np.atleast_2d(np.cov(f1, rowvar=False))
    s2 = np.atleast_2d(np.cov(f2, rowvar=False))
    import warnings
    with warnings.catch_warnings():  # rank-deficient (fewer frames than feature dims): fine
        warnings.simplefilter("ignore")
        covmean = linalg.sqrtm(s1 @ s2)
        if not np.isfinite(covmean).all():
            eps = np.eye(len(s1)) * 1e-6
            covmean = linalg.sqrtm((s1 + eps) @ (s2 + eps))
    covmean = np.real(covmean)
    return float(((mu1 - mu2) ** 2).sum() + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean))


# ---------------------------------------------------------------------------------------
# encoders


def register_encoder(name: str, factory: Callable[..., Encoder]) -> None:
    """Make ``factory(weights=None, image_px=112) -> Encoder`` selectable by name."""
    _ENCODERS[name] = factory


def get_encoder(name: str, weights: str | None = None, image_px: int = 112) -> Encoder:
    if name not in _ENCODERS:
        raise ValueError(f"visual.fd_encoder {name!r}: unknown; registered: "
                         f"{', '.join(sorted(_ENCODERS))}")
    return _ENCODERS[name](weights=weights, image_px=image_px)


def _pixels(weights: str | None = None, image_px: int = 112) -> Encoder:
    def enc(frames: np.ndarray) -> np.ndarray:
        return np.stack([cv2.resize(f, (16, 12), interpolation=cv2.INTER_AREA).ravel()
                         for f in frames]).astype(np.float64) / 255.0
    return enc


def _resnet18(weights: str | None = None, image_px: int = 112) -> Encoder:
    import torch

    from .resnet import resnet18
    net = resnet18(seed=0)
    if weights:
        try:
            sd = torch.load(weights, map_location="cpu", weights_only=True)
        except Exception as e:
            raise ValueError(f"visual.fd_weights {weights}: unreadable ({e})") from e
        missing, unexpected = net.load_state_dict(sd, strict=False)
        if [k for k in missing if not k.startswith("fc.")]:
            raise ValueError(f"visual.fd_weights {weights}: not a ResNet-18 state dict "
                             f"(missing {missing[:3]}...)")
    net.eval()
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)

    def enc(frames: np.ndarray) -> np.ndarray:
        out = []
        with torch.inference_mode():
            for a in range(0, len(frames), 32):
                x = np.stack([cv2.resize(f, (image_px, image_px), interpolation=cv2.INTER_AREA)
                              for f in frames[a:a + 32]])
                x = torch.from_numpy(x).permute(0, 3, 1, 2).float() / 255.0
                out.append(net.features((x - mean) / std).numpy())
        return np.concatenate(out).astype(np.float64)
    return enc


register_encoder("pixels", _pixels)
register_encoder("resnet18", _resnet18)
