"""Digital twin (engine/twin) on one small synthetic mustard episode vs its ground truth."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from engine.artifacts import TwinArtifact
from engine.config import SynthConfig, TwinConfig
from engine.episode import HandTracks, read_episode
from engine.synth.generate import synthesize
from engine.twin import (StereoDenseDepth, StereoSGBMDepth, TwinError, build_twin,
                         colour_guided_fill, rotation_error_deg, write_twin)

FRAMES = 60  # twin runs on the first frames only (test time)


@pytest.fixture(scope="module")
def ep(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("twin") / "mustard"
    synthesize("mustard", 0, out, SynthConfig(width=320, height=240, preview=False))
    return read_episode(out)


@pytest.fixture(scope="module")
def twin(ep):
    return build_twin(ep, TwinConfig(), max_frames=FRAMES)


def test_stereo_depth_absrel(ep) -> None:
    sgbm = StereoSGBMDepth()
    errs = []
    for i, d in enumerate(sgbm.frames(ep)):
        if i % 25:
            continue
        g = ep.depth(i)
        v = (d > 0) & (g > 0)
        assert v.mean() > 0.15  # enough valid pixels
        errs.append(float(np.mean(np.abs(d[v] - g[v]) / g[v])))
    assert np.mean(errs) < 0.1, errs


def _slanted_pair(flat: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A rectified pair of a textured slanted plane (disparity 6 + 0.05·v px) with a
    uniformly coloured 24×24 patch painted on it (``flat``); returns (left, right,
    true disparity), 120×160."""
    H, W = 120, 160
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (H, W + 40)).astype(np.float32), (0, 0), 1.2)
    if flat:
        tex[48:72, 108:132] = 90.0  # left image columns 88..112
    disp = np.repeat((6.0 + 0.05 * np.arange(H, dtype=np.float32))[:, None], W, 1)
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    img = lambda mx: np.repeat(cv2.remap(tex, mx, v, cv2.INTER_LINEAR)[..., None], 3, 2)
    left = img(u + 20.0)  # left(u) = tex(u + 20); right(u - d) = left(u)
    right = img(u + 20.0 + disp)
    return left.clip(0, 255).astype(np.uint8), right.clip(0, 255).astype(np.uint8), disp


def test_colour_guided_fill_plane() -> None:
    """An affine disparity seeded only on a patch's border is filled (nearly) exactly
    inside (the seeds themselves are smoothed a little: the backend keeps its seeds)."""
    H, W = 40, 50
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    truth = 10.0 + 0.1 * u - 0.05 * v
    seeds = truth.copy()
    seeds[3:-3, 3:-3] = 0.0
    rgb = np.full((H, W, 3), 120, np.uint8)
    dense, support = colour_guided_fill(rgb, seeds, np.ones_like(seeds), leak=1e-6)
    assert np.abs(dense - truth)[3:-3, 3:-3].max() < 0.02  # px, of 8..15 px
    assert support.min() > 0.9
    # a differently coloured region without seeds gets little support (stays invalid)
    rgb[10:30, 15:35] = (20, 200, 20)
    seeds2 = np.where((v > 5) & (v < 35) & (u > 10) & (u < 40), 0.0, truth).astype(np.float32)
    _, support2 = colour_guided_fill(rgb, seeds2, np.ones_like(seeds2))
    assert support2[20, 25] < 0.3 < support2[3, 3]


def test_stereo_dense_fills_textureless_patch() -> None:
    left, right, disp = _slanted_pair(flat=True)
    fx, B = 100.0, 0.1
    truth = fx * B / disp
    patch = np.zeros(disp.shape, bool)
    patch[48:72, 88:112] = True  # the flat patch
    inner = np.zeros(disp.shape, bool)
    inner[54:66, 94:106] = True  # beyond the texture windows of its border
    sparse = StereoSGBMDepth().compute(left, right, fx, B)
    dense, conf = StereoDenseDepth().compute_with_confidence(left, right, fx, B)
    assert (sparse[inner] > 0).mean() < 0.1  # SGBM leaves the flat patch empty
    assert (dense[patch] > 0).mean() > 0.95
    rel = np.abs(dense - truth) / truth
    assert np.median(rel[patch]) < 0.03, np.median(rel[patch])
    ok = (dense > 0)
    assert ok[:, 40:].mean() > 0.9 and np.median(rel[ok]) < 0.02
    assert np.all(conf[patch & (sparse == 0)] <= 0.5) and np.all(conf[~ok] == 0)
    assert conf.max() == 1.0
    # the left strip SGBM leaves empty (numDisparities wide) is matched when padded
    assert (sparse[:, 20:40] > 0).mean() == 0.0 and (dense[:, 20:40] > 0).mean() > 0.8


def test_stereo_dense_on_episode(ep) -> None:
    """On the synthetic render the dense backend covers far more of the in-range pixels
    than the sparse SGBM (docs/twin.md has the measured numbers)."""
    fx, B = ep.camera.fx, ep.stereo_baseline_m
    dense, sparse = StereoDenseDepth(), StereoSGBMDepth()
    for i, (left, right) in enumerate(zip(ep.rgb_frames(), ep.stereo_right_frames())):
        if i > 0:
            break
        g = ep.depth(i)
        inr = (g > 0) & (g <= 3.0)
        d, conf = dense.compute_with_confidence(left, right, fx, B)
        s = sparse.compute(left, right, fx, B)
        v = d > 0
        assert (v & inr).sum() / inr.sum() > max(0.6, 1.5 * ((s > 0) & inr).sum() / inr.sum())
        assert np.mean(np.abs(d[v] - g[v]) / g[v]) < 0.12
        assert np.all((conf > 0) == v)


def test_hand_mask_iou(ep, twin) -> None:
    ious = []
    for i in range(0, FRAMES, 6):
        pred, gt = twin.hand_masks[i], ep.gt_human_mask(i)
        ious.append((pred & gt).sum() / max(1, (pred | gt).sum()))
    assert np.mean(ious) > 0.7, ious


def test_object_tracking_and_alignment(ep, twin, tmp_path: Path) -> None:
    name = ep.task_object
    est, vis = twin.object_poses[name], twin.object_visible[name]
    gt = ep.gt_object_poses()[name][:FRAMES]
    assert vis.sum() > FRAMES // 2
    err = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)[vis]
    assert np.median(err) < 0.02, np.median(err)
    rot = [rotation_error_deg(a[:3, :3], b[:3, :3], "z") for a, b in zip(est[vis], gt[vis])]
    assert np.median(rot) < 10.0
    assert twin.alignment.source == "plane"
    assert abs(twin.alignment.table_height_m - ep.meta.extra["table_top_z_m"]) < 0.01
    summary = write_twin(twin, tmp_path)
    art = TwinArtifact.read(tmp_path)
    assert art.summary == summary
    masks = art.hand_masks
    assert masks is not None and masks.shape == (FRAMES, 240, 320)
    assert np.array_equal(masks, twin.hand_masks)
    assert art.object_poses[name].shape == (FRAMES, 4, 4)
    np.testing.assert_array_equal(art.object_poses[name], twin.object_poses[name])
    np.testing.assert_array_equal(art.T_sim_world, twin.alignment.T_sim_world)
    conf = twin.object_confidence[name]  # tracked on the given depth: mostly confident
    assert conf.shape == (FRAMES,) and 0.0 <= conf.min() and conf.max() <= 1.0
    assert np.median(conf[vis]) > 0.5, np.median(conf[vis])
    np.testing.assert_array_equal(art.object_confidence[name], conf)


def test_object_never_visible(ep, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ep, "depth", lambda i: np.zeros((240, 320), np.float32))
    with pytest.raises(TwinError, match="mustard"):
        build_twin(ep, TwinConfig(depth_source="given"), max_frames=5)


def test_no_keypoints(ep, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ep, "hands", HandTracks.missing(ep.num_frames))
    with pytest.raises(TwinError, match="hands.npz"):
        build_twin(ep, max_frames=5)


def test_non_watertight_mesh(ep, monkeypatch: pytest.MonkeyPatch) -> None:
    meshes = ep.meshes()
    m = meshes[ep.task_object]
    meshes[ep.task_object] = trimesh.Trimesh(m.vertices, m.faces[:-10], process=False)
    monkeypatch.setattr(ep, "meshes", lambda: meshes)
    with pytest.raises(TwinError, match=ep.mesh_path(ep.task_object).name):
        build_twin(ep, max_frames=5)


@pytest.mark.slow
def test_partial_colour_segment_initialises_the_whole_hammer(tmp_path) -> None:
    """hammer seed 3: the prompt's colour region holds only the metal head (the wooden
    handle differs in colour); the depth-grown hypotheses + render-and-compare score put
    the hammer the right way round at frame 0 (it used to lie flipped end for end)."""
    from engine.twin.object_track import ICPTracker, rotation_error_deg

    synthesize("hammer", 3, tmp_path / "h", SynthConfig(width=320, height=240, preview=False,
                                                        write_stereo=False))
    ep = read_episode(tmp_path / "h")
    tr = ICPTracker(ep.meshes()["hammer"])
    tr.table_z_m = ep.meta.extra["table_top_z_m"]
    tr.start(ep.depth(0), ep.camera, ep.camera_poses[0], ep.gt_human_mask(0),
             ep.prompt_point, rgb=ep.read_rgb(0))
    gt = ep.gt_object_poses()["hammer"][0]
    assert np.linalg.norm(tr.pose[:3, 3] - gt[:3, 3]) < 0.04
    assert rotation_error_deg(tr.pose[:3, :3], gt[:3, :3], "none") < 10.0


def test_estimated_depth_is_kept_and_fits_use_matches(ep, twin, tmp_path: Path) -> None:
    """stereo_dense: the twin keeps the depth it ran on (twin_depth.npz, read by human
    removal), fits the table on matches only; the given-depth twin stores none."""
    assert twin.depth_mm is None and twin.summary()["depth_stored"] is False
    n = 3
    res = build_twin(ep, TwinConfig(depth_source="stereo_dense"), max_frames=n)
    assert res.depth_mm is not None and res.depth_mm.shape == (n, 240, 320)
    assert res.depth_mm.dtype == np.uint16
    assert 0.1 < res.match_fraction < (res.depth_mm > 0).mean()  # matches < all depth
    assert abs(res.alignment.table_height_m - ep.meta.extra["table_top_z_m"]) < 0.01
    assert all(r["depth"] in ("matches", "filled") for r in res.track_log)
    write_twin(res, tmp_path)
    art = TwinArtifact.read(tmp_path, depth=True)
    assert art.summary["depth_stored"] is True
    np.testing.assert_array_equal(art.depth_mm, res.depth_mm)
    np.testing.assert_allclose(art.depth_m()[0], res.depth_mm[0] * 1e-3, atol=1e-6)
    assert TwinArtifact.read(tmp_path).depth_mm is None  # not loaded unless asked
    write_twin(twin, tmp_path)  # a given-depth twin over it: no stale depth file left
    assert not (tmp_path / TwinArtifact.DEPTH_NPZ).exists()


def test_given_poses_pass_through_with_confidence_one(ep, monkeypatch: pytest.MonkeyPatch,
                                                      tmp_path: Path) -> None:
    """Given object poses (object_poses.npz) are used bit for bit, with confidence 1 on
    every frame, so the solver's reference interpolates nothing."""
    from engine.twin.track_filter import interpolate_low_confidence
    given = {k: np.asarray(v) for k, v in ep.gt_object_poses().items()}
    monkeypatch.setattr(ep, "object_poses", lambda: given)
    res = build_twin(ep, TwinConfig(depth_source="given"), max_frames=5)
    for name, p in res.object_poses.items():
        np.testing.assert_array_equal(p, given[name][:5])
        np.testing.assert_array_equal(res.object_confidence[name], np.ones(5, np.float32))
        assert res.pose_source[name] == "given"
        assert interpolate_low_confidence(p, res.object_confidence[name], 0.3) is p
    write_twin(res, tmp_path)
    art = TwinArtifact.read(tmp_path)
    assert set(art.object_confidence) == set(given)
    assert art.summary["version"] == "3"
