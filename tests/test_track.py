"""Object tracking without given poses (engine/twin/object_track.py, track_filter.py):
flip hypotheses at initialisation, occlusion → low confidence, re-acquisition after a
loss, confidence-weighted smoothing and the solver reference's interpolation.

The scenes are rendered here by z-buffered point splatting of the synthetic world's own
hammer mesh over an analytic table plane (no simulator: each test runs in seconds)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.artifacts import TwinArtifact
from engine.episode import CameraIntrinsics
from engine.synth.objects import hammer
from engine.twin.object_track import ICPTracker, rotation_error_deg
from engine.twin.track_filter import interpolate_low_confidence, smooth_track

TABLE_Z = 0.75
W, H = 240, 180
CAM = CameraIntrinsics.from_fov(W, H, 60.0)
OBJ_RGB = np.array([200, 40, 40], np.uint8)
TABLE_RGB = np.array([110, 110, 110], np.uint8)


def _look_at(eye, target) -> np.ndarray:
    """T_world_cam of an OpenCV camera (x right, y down, z forward) at ``eye``."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T


T_WC = _look_at(np.array([0.0, -0.45, 1.25]), [0.0, 0.0, TABLE_Z])


@pytest.fixture(scope="module")
def mesh():
    return hammer(np.random.default_rng(0)).mesh()


@pytest.fixture(scope="module")
def surface(mesh):
    import trimesh
    pts, _ = trimesh.sample.sample_surface(mesh, 150_000, seed=2)
    return np.asarray(pts)


def render(surface: np.ndarray, T_world_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray]:
    """(depth float32 [H, W] m, rgb uint8 [H, W, 3], object mask) of the object at
    T_world_obj resting over the table plane z = TABLE_Z."""
    vv, uu = np.mgrid[0:H, 0:W]
    rays = CAM.unproject(np.stack([uu, vv], -1).astype(float), 1.0)  # camera frame, z = 1
    dw = rays @ T_WC[:3, :3].T
    t = (TABLE_Z - T_WC[2, 3]) / dw[..., 2]
    depth = np.where(t > 0, t, 0.0)  # z-depth = t for rays with z = 1
    p = surface @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]
    Tcw = np.linalg.inv(T_WC)
    pc = p @ Tcw[:3, :3].T + Tcw[:3, 3]
    uv = np.round(CAM.project(pc)).astype(int)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    flat = uv[ok, 1] * W + uv[ok, 0]
    zbuf = np.full(H * W, np.inf)
    np.minimum.at(zbuf, flat, pc[ok, 2])
    zbuf = zbuf.reshape(H, W)
    obj = zbuf < depth
    depth = np.where(obj, zbuf, depth).astype(np.float32)
    rgb = np.where(obj[..., None], OBJ_RGB, TABLE_RGB).astype(np.uint8)
    return depth, rgb, obj


def pose(x: float, y: float, yaw: float, R_extra: np.ndarray | None = None,
         lowest: float | None = None, mesh=None) -> np.ndarray:
    """T_world_obj at (x, y), turned by ``yaw`` about z (after ``R_extra``), resting on
    the table (its lowest vertex at TABLE_Z)."""
    T = np.eye(4)
    R = Rotation.from_euler("z", yaw).as_matrix()
    if R_extra is not None:
        R = R @ R_extra
    T[:3, :3] = R
    T[:3, 3] = [x, y, TABLE_Z - float((np.asarray(mesh.vertices) @ R[2]).min())]
    return T


def _errors(T: np.ndarray, T_true: np.ndarray, mesh=None) -> tuple[float, float]:
    """(position error m, rotation error deg); with ``mesh``: (the larger error of the
    handle's two ends — butt and head — m, the larger angle of the handle axis and of
    the head's axis up to its sign, deg), which ignores the hammer's one true symmetry
    (a half turn about its handle)."""
    if mesh is None:
        return (float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])),
                rotation_error_deg(T[:3, :3], T_true[:3, :3], "none"))
    ends = np.array([[0.0, 0, 0, 1], [mesh.bounds[1, 0], 0, 0, 1]])
    e = np.linalg.norm((ends @ T.T - ends @ T_true.T)[:, :3], axis=1).max()
    c = float(np.clip(T[:3, 0] @ T_true[:3, 0], -1, 1))
    h = float(np.clip(abs(T[:3, 2] @ T_true[:3, 2]), 0, 1))
    return float(e), float(np.degrees(max(np.arccos(c), np.arccos(h))))


def test_flipped_initial_guess_is_recovered(mesh, surface) -> None:
    """The hammer is tilted over by 120° about its head's cross axis (far from any
    upright hypothesis); the hint (a previous pose) has it turned end for end.
    Initialisation tries the hint's 180° flips about the mesh's principal axes (and the
    upright yaws with theirs) and keeps the best fit: the true pose, not the flip (the old
    hypotheses — upright yaws, the hint's rotation and the hint itself — left it flipped,
    0.29 m / 179°)."""
    T_true = pose(0.02, 0.03, 0.6, Rotation.from_euler("y", -120, degrees=True).as_matrix(),
                  mesh=mesh)
    depth, _, obj = render(surface, T_true)
    tr = ICPTracker(mesh)
    tr.table_z_m = TABLE_Z
    from engine.twin.object_track import backproject
    pts, _ = backproject(depth, CAM, T_WC, obj)
    flip = np.eye(4)
    flip[:3, :3] = Rotation.from_euler("y", 180, degrees=True).as_matrix()
    centre = np.eye(4)
    centre[:3, 3] = -mesh.bounds.mean(0)
    hint = T_true @ np.linalg.inv(centre) @ flip @ centre  # end for end about the centre
    assert _errors(hint, T_true, mesh)[1] > 170
    T, rms, _ = tr.initialise(pts, T_hint=hint, view=(depth, CAM, T_WC, None))
    e_p, e_r = _errors(T, T_true, mesh)
    assert e_p < 0.01 and e_r < 5.0, (e_p, e_r, rms)


def test_occlusion_gives_low_confidence_and_the_object_is_reacquired(mesh, surface) -> None:
    """Frames 0-2 see the hammer; frame 3 has it fully under the hand mask (occluded:
    not visible, confidence 0, the pose follows the motion prior); meanwhile it moved
    27 cm and turned 35° (no point of it within the tracking gate), and from frame 4 on it is seen
    again: the tracker re-acquires it from its colour segment within a few frames."""
    A = pose(-0.04, 0.0, 0.3, mesh=mesh)
    B = pose(0.08, 0.25, 0.3 + np.radians(35), mesh=mesh)
    tr = ICPTracker(mesh)
    tr.table_z_m = TABLE_Z
    depth, rgb, obj = render(surface, A)
    c = T_WC[:3, :3].T @ (A[:3, :3] @ mesh.bounds.mean(0) + A[:3, 3] - T_WC[:3, 3])
    prompt = CAM.project(c)
    none = np.zeros((H, W), bool)
    tr.start(depth, CAM, T_WC, none, prompt, rgb=rgb)
    assert _errors(tr.pose, A, mesh)[0] < 0.01
    logs = []
    for i in range(1, 10):
        T_true = A if i < 3 else B
        depth, rgb, obj = render(surface, T_true)
        hand = obj if i == 3 else none
        if i == 3:
            from scipy.ndimage import binary_dilation
            hand = binary_dilation(obj, iterations=4)
        r = tr.step(depth, CAM, T_WC, hand, rgb)
        logs.append((r, _errors(tr.pose, T_true, mesh)))
    r2, _ = logs[1]
    assert r2["visible"] and r2["confidence"] > 0.5  # frame 2: seen, confident
    r3, _ = logs[2]
    assert not r3["visible"] and r3["confidence"] == 0.0  # frame 3: occluded
    assert any(r["reacquired"] for r, _ in logs[3:])
    r9, (e_p, e_r) = logs[-1]
    assert r9["visible"] and r9["confidence"] > 0.5, r9
    assert e_p < 0.01 and e_r < 5.0, (e_p, e_r)


def test_smoothing_does_not_lag_and_ignores_unconfident_frames() -> None:
    """A constant-velocity track with noise on one frame and a wild pose on an
    unconfident frame: the confidence-weighted local line keeps the motion exactly (no
    lag) and is not pulled by the unconfident frame."""
    N = 20
    P = np.tile(np.eye(4), (N, 1, 1))
    t = np.arange(N)
    P[:, 0, 3] = 0.01 * t  # 1 cm / frame along x
    P[:, :3, :3] = Rotation.from_euler("z", 0.05 * t[:, None]).as_matrix()
    truth = P.copy()
    conf = np.ones(N)
    P[10, :3, 3] += [0.5, -0.4, 0.3]  # garbage where the tracker was not confident
    conf[10] = 0.0
    S = smooth_track(P, conf)
    good = conf > 0
    np.testing.assert_allclose(S[good, :3, 3], truth[good, :3, 3], atol=1e-9)
    np.testing.assert_allclose(S[good, :3, :3], truth[good, :3, :3], atol=1e-9)
    np.testing.assert_array_equal(S[10], P[10])  # unconfident: left to the reference


def test_reference_interpolates_low_confidence_frames_given_poses_unchanged() -> None:
    """Frames below the threshold come from the confident neighbours (linear position,
    slerp rotation); the ends hold the nearest confident pose; with confidence 1 on
    every frame (given poses) the input array itself comes back."""
    N = 9
    P = np.tile(np.eye(4), (N, 1, 1))
    P[:, 0, 3] = np.arange(N) * 0.02
    P[:, :3, :3] = Rotation.from_euler("z", np.arange(N)[:, None] * 0.1).as_matrix()
    truth = P.copy()
    P[[0, 4, 5]] = np.eye(4) * 3.0  # rubbish on low-confidence frames
    conf = np.ones(N)
    conf[[0, 4, 5]] = [0.1, 0.0, 0.2]
    out = interpolate_low_confidence(P, conf, 0.3)
    np.testing.assert_allclose(out[4:6], truth[4:6], atol=1e-9)
    np.testing.assert_allclose(out[0], truth[1])
    np.testing.assert_array_equal(out[[1, 2, 3, 6, 7, 8]], truth[[1, 2, 3, 6, 7, 8]])
    assert interpolate_low_confidence(truth, np.ones(N), 0.3) is truth


def test_twin_artifact_keeps_object_confidence(tmp_path: Path) -> None:
    """object_confidence/<name> round-trips; an artifact without it (twin v2) reads as
    empty (every frame confident for the solver)."""
    N = 4
    art = TwinArtifact(object_poses={"a": np.tile(np.eye(4), (N, 1, 1))},
                       object_visible={"a": np.ones(N, bool)},
                       hand_masks=np.zeros((N, 8, 8), bool), T_sim_world=np.eye(4),
                       table_height_m=0.7, summary={},
                       object_confidence={"a": np.array([1, 0.5, 0, 1], np.float32)})
    art.write(tmp_path / "t")
    back = TwinArtifact.read(tmp_path / "t")
    np.testing.assert_array_equal(back.object_confidence["a"], [1, 0.5, 0, 1])
    art.object_confidence = {}
    art.write(tmp_path / "u")
    assert TwinArtifact.read(tmp_path / "u").object_confidence == {}
