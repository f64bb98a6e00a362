"""The canonical human-episode format: writer → validate → reader round trip, and one
Problem (right file, right field) per malformed input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from engine.episode import (ARIA_NAMES, ARIA_TO_OURS, LANDMARK_INDEX, LANDMARK_NAMES,
                            OURS_TO_ARIA, THUMB_CMC_FRACTION, WHOLE_FILE, CameraIntrinsics,
                            EpisodeError, EpisodeWriter, HandTracks, Problem, VideoWriter,
                            aria_to_ours, count_frames, format_problems, read_episode,
                            read_video, validate_episode, wrist_pose_from_keypoints)

N, W, H = 6, 64, 48
BASELINE = 0.06


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def camera_poses(n: int = N) -> np.ndarray:
    """Head camera looking along world +x, tilted down, slowly panning."""
    # OpenCV camera axes in world: x_cam = -y_world, y_cam = -z_world, z_cam = +x_world.
    base = np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3] = rot_z(0.02 * i) @ base
        T[i, :3, 3] = [0.0, 0.01 * i, 1.4]
    return T


def rgb_frame(i: int, shift: int = 0) -> np.ndarray:
    """Smooth gradients (mp4 compresses them well)."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    img = np.stack([(u * 3 + 10 * i + shift) % 256, v * 4, np.full_like(u, 100 + 10 * i)], -1)
    return img.astype(np.uint8)


def depth_frame(i: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = 0.5 + 0.005 * u + 0.002 * v + 0.01 * i
    d[0, 0] = 0.0  # invalid pixel
    return d


def right_hand_keypoints(n: int = N) -> np.ndarray:
    """A flat right hand, palm down, fingers along world +x, thumb toward +y."""
    kp = np.zeros((21, 3))
    finger_y = {"index": 0.02, "middle": 0.0, "ring": -0.02, "pinky": -0.04}
    for f, y in finger_y.items():
        for k, joint in enumerate(("mcp", "pip", "dip", "tip")):
            kp[LANDMARK_INDEX[f"{f}_{joint}"]] = [0.09 + 0.03 * k, y, 0]
    for k, joint in enumerate(("cmc", "mcp", "ip", "tip")):
        kp[LANDMARK_INDEX[f"thumb_{joint}"]] = [0.02 + 0.025 * k, 0.03 + 0.01 * k, 0]
    out = np.empty((n, 21, 3))
    for i in range(n):
        out[i] = kp + [0.4 + 0.01 * i, 0.0, 0.8]
    return out


def hand_tracks(n: int = N) -> HandTracks:
    tracks = HandTracks.missing(n)
    kp = right_hand_keypoints(n)
    tracks.keypoints[:, 1] = kp
    tracks.wrist_pose[:, 1] = wrist_pose_from_keypoints(kp, "right")
    tracks.confidence[:, 1] = 0.9
    return tracks


def box_mesh() -> trimesh.Trimesh:
    return trimesh.creation.box((0.05, 0.05, 0.05))


def object_poses(n: int = N) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = [[0.5, 0.0, 0.75 + 0.01 * i] for i in range(n)]
    return T


CAMERA = CameraIntrinsics(W, H, np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]]))


def write_episode(out: Path) -> Path:
    with EpisodeWriter(out, episode_id="ep0", source="synthetic", task="pick_box", fps=10.0,
                       camera=CAMERA, hands=["right"], task_object="box",
                       prompt_point=(30.5, 20.0), stereo_baseline_m=BASELINE,
                       extra={"seed": 3}) as w:
        for i in range(N):
            mask = np.zeros((H, W), bool)
            mask[10:20, 5 + i:15 + i] = True
            labels = np.zeros((H, W), np.uint8)
            labels[30:40, 30:40] = 1
            w.add_frame(rgb_frame(i), depth_m=depth_frame(i), stereo_right=rgb_frame(i, 5),
                        gt_human_mask=mask, gt_object_labels=labels)
        gt = {"object_poses": {"box": object_poses()},
              "contacts": {"box_right": np.arange(N) > 2},
              "joint_angles": np.zeros((N, 2, 3)), "joint_names": ["a", "b", "c"],
              "keypoints": hand_tracks().keypoints, "labels": ["box"],
              "success": {"success": True, "criteria": {"lift_m": 0.05}},
              "meta": {"scene": "table"}}
        return w.finish(camera_poses(), hand_tracks(), {"box": box_mesh()},
                        object_poses={"box": object_poses()}, gt=gt)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_episode(tmp_path_factory.mktemp("pristine") / "ep0")


@pytest.fixture
def ep(pristine: Path, tmp_path: Path) -> Path:
    """A fresh copy of the valid episode to break."""
    return Path(shutil.copytree(pristine, tmp_path / "ep0"))


def only_problem(path: Path) -> Problem:
    problems = validate_episode(path)
    assert len(problems) == 1, format_problems(problems)
    return problems[0]


def edit_json(path: Path, **changes: object) -> None:
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


def edit_npz(path: Path, **changes: np.ndarray) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez(path, **arrays)


# --------------------------------------------------------------------------- valid round trip
def test_valid_episode_has_no_problems(pristine: Path) -> None:
    assert validate_episode(pristine) == []
    assert not list(pristine.parent.glob("*.partial-*"))


def test_round_trip(pristine: Path) -> None:
    e = read_episode(pristine)
    assert (e.num_frames, e.fps, e.meta.id, e.meta.source) == (N, 10.0, "ep0", "synthetic")
    assert e.meta.hands == ["right"] and e.task_object == "box"
    assert e.prompt_point == (30.5, 20.0) and e.meta.extra == {"seed": 3}
    np.testing.assert_allclose(e.camera.K, CAMERA.K)
    assert e.camera.size == (W, H)
    np.testing.assert_array_equal(e.camera_poses, camera_poses())
    ref = hand_tracks()
    np.testing.assert_array_equal(e.hands.confidence, ref.confidence)
    np.testing.assert_array_equal(e.hands.keypoints, ref.keypoints)  # NaN == NaN here
    np.testing.assert_array_equal(e.hands.wrist_pose, ref.wrist_pose)
    assert e.hands.keypoints.dtype == np.float32 and e.hands.wrist_pose.dtype == np.float64

    frames = list(e.rgb_frames())
    assert len(frames) == N and frames[0].dtype == np.uint8 and frames[0].shape == (H, W, 3)
    for i, f in enumerate(frames):
        assert np.abs(f.astype(int) - rgb_frame(i)).mean() < 20
    for i in (3, 1, 5, 0):  # random access equals sequential decoding
        np.testing.assert_array_equal(e.read_rgb(i), frames[i])
    right = list(e.stereo_right_frames())
    assert len(right) == N and np.abs(right[2].astype(int) - rgb_frame(2, 5)).mean() < 20
    np.testing.assert_allclose(e.right_camera_poses()[:, :3, 3],
                               camera_poses()[:, :3, 3] + BASELINE * camera_poses()[:, :3, 0])

    d = e.depth(4)
    assert d.dtype == np.float32 and d.shape == (H, W) and d[0, 0] == 0.0
    np.testing.assert_allclose(d[1:], depth_frame(4)[1:], atol=0.0006)

    mesh = e.meshes()["box"]
    np.testing.assert_allclose(mesh.extents, [0.05] * 3, atol=1e-6)
    assert e.mesh_path("box") == (pristine / "objects" / "box.obj").resolve()
    np.testing.assert_array_equal(e.object_poses()["box"], object_poses())

    assert e.has_gt
    assert e.gt_human_mask(2).dtype == bool and e.gt_human_mask(2)[15, 10]
    assert e.gt_object_labels(0)[35, 35] == 1 and e.gt_meta()["labels"] == ["box"]
    assert e.gt_meta()["scene"] == "table" and e.gt_meta()["joint_names"] == ["a", "b", "c"]
    np.testing.assert_array_equal(e.gt_object_poses()["box"], object_poses())
    np.testing.assert_array_equal(e.gt_contacts()["box_right"], np.arange(N) > 2)
    assert e.gt_joint_angles().shape == (N, 2, 3)
    np.testing.assert_array_equal(e.gt_keypoints(), ref.keypoints)
    assert e.gt_success() == {"success": True, "criteria": {"lift_m": 0.05}}
    e.close()


def test_writer_replaces_existing_episode(pristine: Path, tmp_path: Path) -> None:
    out = Path(shutil.copytree(pristine, tmp_path / "ep0"))
    (out / "stale.txt").write_text("old")
    assert write_episode(out) == out.absolute()
    assert not (out / "stale.txt").exists() and validate_episode(out) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep0"]


# ------------------------------------------------------------------------ malformed inputs
def test_missing_hands(ep: Path) -> None:
    (ep / "hands.npz").unlink()
    assert only_problem(ep) == Problem("hands.npz", WHOLE_FILE, "file not found")


def test_missing_episode_json(ep: Path) -> None:
    (ep / "episode.json").unlink()
    p = only_problem(ep)
    assert (p.file, p.field) == ("episode.json", WHOLE_FILE)


def test_nan_keypoints_with_confidence(ep: Path) -> None:
    kp = hand_tracks().keypoints
    kp[2, 1, 5] = np.nan
    kp[4, 1, 0] = np.nan
    edit_npz(ep / "hands.npz", keypoints=kp)
    p = only_problem(ep)
    assert (p.file, p.field) == ("hands.npz", "keypoints")
    assert "2 of 6 frames" in p.message and "frame 2, right hand" in p.message


def test_length_mismatch(ep: Path) -> None:
    np.save(ep / "camera_poses.npy", camera_poses()[:-1])
    p = only_problem(ep)
    assert (p.file, p.field) == ("camera_poses.npy", "num_frames")
    assert "5 frames" in p.message and "6 frames" in p.message


def test_wrong_num_frames_in_meta_blames_meta_once(ep: Path) -> None:
    edit_json(ep / "episode.json", num_frames=7)
    p = only_problem(ep)
    assert (p.file, p.field) == ("episode.json", "num_frames")


def test_wrong_keypoint_shape(ep: Path) -> None:
    edit_npz(ep / "hands.npz", keypoints=hand_tracks().keypoints[:, :, :20])
    p = only_problem(ep)
    assert (p.file, p.field) == ("hands.npz", "keypoints") and "[6, 2, 20, 3]" in p.message


def test_unreadable_video(ep: Path) -> None:
    (ep / "rgb.mp4").write_bytes(b"this is not a video" * 50)
    assert only_problem(ep) == Problem("rgb.mp4", "video", "cannot decode video")


@pytest.mark.parametrize("bad", ["../evil.obj", "objects/../../evil.obj", "/tmp/evil.obj"])
def test_mesh_path_escaping(ep: Path, bad: str) -> None:
    shutil.copy(ep / "objects" / "box.obj", ep.parent / "evil.obj")  # exists, still refused
    edit_json(ep / "episode.json", objects={"box": {"mesh": bad}})
    p = only_problem(ep)
    assert (p.file, p.field) == ("episode.json", "objects.box.mesh")
    assert ("absolute" if bad.startswith("/") else "escapes") in p.message


def test_mesh_symlink_escaping(ep: Path) -> None:
    shutil.copy(ep / "objects" / "box.obj", ep.parent / "evil.obj")
    (ep / "objects" / "box.obj").unlink()
    (ep / "objects" / "box.obj").symlink_to(ep.parent / "evil.obj")
    p = only_problem(ep)
    assert (p.file, p.field) == ("episode.json", "objects.box.mesh") and "escapes" in p.message


def test_mesh_in_millimetres(ep: Path) -> None:
    box_mesh().apply_scale(1000.0).export(ep / "objects" / "box.obj")
    p = only_problem(ep)
    assert (p.file, p.field) == ("objects/box.obj", "extent") and "millimetres" in p.message


def test_missing_and_empty_mesh(ep: Path) -> None:
    (ep / "objects" / "box.obj").write_text("# nothing here\n")
    assert only_problem(ep) == Problem("objects/box.obj", WHOLE_FILE, "mesh is empty (no faces)")
    (ep / "objects" / "box.obj").unlink()
    p = only_problem(ep)
    assert (p.file, p.field) == ("objects/box.obj", WHOLE_FILE) and "not found" in p.message


def test_non_orthonormal_camera_pose(ep: Path) -> None:
    T = camera_poses()
    T[3, :3, :3] *= 1.2
    np.save(ep / "camera_poses.npy", T)
    p = only_problem(ep)
    assert (p.file, p.field) == ("camera_poses.npy", "rotation") and "frame 3" in p.message


def test_camera_translation_in_millimetres(ep: Path) -> None:
    T = camera_poses()
    T[:, :3, 3] *= 1000.0
    np.save(ep / "camera_poses.npy", T)
    p = only_problem(ep)
    assert (p.file, p.field) == ("camera_poses.npy", "translation")
    assert "looks like millimetres, expected metres" in p.message


def test_unknown_key_in_episode_json(ep: Path) -> None:
    edit_json(ep / "episode.json", colour="red")
    assert only_problem(ep) == Problem("episode.json", "colour", "unknown key")


def test_unsupported_schema_version(ep: Path) -> None:
    edit_json(ep / "episode.json", schema_version="2.0")
    p = only_problem(ep)
    assert (p.file, p.field) == ("episode.json", "schema_version")


def test_frame_size_mismatch(ep: Path) -> None:
    with VideoWriter(ep / "rgb.mp4", 10.0, 32, 24) as v:
        for _ in range(N):
            v.write(np.zeros((24, 32, 3), np.uint8))
    p = only_problem(ep)
    assert (p.file, p.field) == ("rgb.mp4", "frame_size") and "32x24" in p.message


def test_declared_hand_never_tracked(ep: Path) -> None:
    edit_json(ep / "episode.json", hands=["left", "right"])
    p = only_problem(ep)
    assert (p.file, p.field) == ("hands.npz", "confidence") and "'left'" in p.message


def test_object_poses_unknown_object(ep: Path) -> None:
    np.savez(ep / "object_poses.npz", box=object_poses(), ghost=object_poses())
    p = only_problem(ep)
    assert (p.file, p.field) == ("object_poses.npz", "ghost")


def test_missing_folder(tmp_path: Path) -> None:
    p = only_problem(tmp_path / "nope")
    assert (p.file, p.field) == (".", WHOLE_FILE)


def test_read_episode_raises_with_problems(ep: Path) -> None:
    (ep / "hands.npz").unlink()
    edit_json(ep / "episode.json", colour="red")
    with pytest.raises(EpisodeError) as info:
        read_episode(ep)
    assert len(info.value.problems) == 2
    for p in info.value.problems:
        assert str(p) in str(info.value)
    assert str(Problem("a.json", "x", "y")) == "a.json: x: y"


# --------------------------------------------------------------------------------- writer
def test_writer_parent_is_a_file(tmp_path: Path) -> None:
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    with pytest.raises(EpisodeError, match="not_a_dir"):
        EpisodeWriter(blocker / "ep", episode_id="e", source="synthetic", task="t", fps=10,
                      camera=CAMERA, hands=["right"], task_object="box")


def test_writer_out_dir_is_a_file(tmp_path: Path) -> None:
    (tmp_path / "ep").write_text("x")
    with pytest.raises(EpisodeError, match="ep"):
        EpisodeWriter(tmp_path / "ep", episode_id="e", source="synthetic", task="t", fps=10,
                      camera=CAMERA, hands=["right"], task_object="box")


def test_writer_aborted_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "ep"
    with pytest.raises(RuntimeError):
        with EpisodeWriter(out, episode_id="e", source="synthetic", task="t", fps=10,
                           camera=CAMERA, hands=["right"], task_object="box") as w:
            w.add_frame(rgb_frame(0))
            assert w.partial.is_dir()
            raise RuntimeError("crash mid-episode")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_bad_frames(tmp_path: Path) -> None:
    w = EpisodeWriter(tmp_path / "ep", episode_id="e", source="synthetic", task="t", fps=10,
                      camera=CAMERA, hands=["right"], task_object="box")
    with pytest.raises(ValueError, match="rgb"):
        w.add_frame(np.zeros((H, W), np.uint8))
    with pytest.raises(ValueError, match="depth_m"):
        w.add_frame(rgb_frame(0), depth_m=np.zeros((H, W + 1)))
    with pytest.raises(ValueError, match="stereo_right"):
        w.add_frame(rgb_frame(0), stereo_right=rgb_frame(0))
    w.add_frame(rgb_frame(0), depth_m=depth_frame(0))
    with pytest.raises(ValueError, match="depth_m"):
        w.add_frame(rgb_frame(1))  # depth on frame 0 → on every frame
    with pytest.raises(ValueError, match="camera_poses"):
        w.finish(camera_poses(2), hand_tracks(1), {"box": box_mesh()})
    assert list(tmp_path.iterdir()) == []  # a failed finish() aborts


def test_writer_rejects_odd_image_size(tmp_path: Path) -> None:
    odd = CameraIntrinsics.from_fov(65, 49, 60.0)
    with pytest.raises(ValueError, match="even"):
        EpisodeWriter(tmp_path / "ep", episode_id="e", source="synthetic", task="t", fps=10,
                      camera=odd, hands=["right"], task_object="box")
    assert list(tmp_path.iterdir()) == []


def test_writer_refuses_to_commit_invalid_episode(tmp_path: Path) -> None:
    w = EpisodeWriter(tmp_path / "ep", episode_id="e", source="synthetic", task="t", fps=10,
                      camera=CAMERA, hands=["left", "right"], task_object="box")
    w.add_frame(rgb_frame(0))
    with pytest.raises(EpisodeError) as info:
        w.finish(camera_poses(1), hand_tracks(1), {"box": box_mesh()})
    assert [(p.file, p.field) for p in info.value.problems] == [("hands.npz", "confidence")]
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------- helpers / tables
def test_aria_to_ours() -> None:
    rng = np.random.default_rng(0)
    ours = rng.normal(size=(4, 2, 21, 3)).astype(np.float32)
    aria = np.empty_like(ours)
    for j, i in enumerate(OURS_TO_ARIA):
        aria[..., j, :] = ours[..., i, :] if i >= 0 else 123.0  # palm_center: dropped
    back = aria_to_ours(aria)
    assert back.dtype == np.float32 and back.shape == ours.shape
    keep = [i for i, n in enumerate(LANDMARK_NAMES) if n != "thumb_cmc"]
    np.testing.assert_array_equal(back[..., keep, :], ours[..., keep, :])
    w, mcp = ours[..., 0, :], ours[..., LANDMARK_INDEX["thumb_mcp"], :]
    np.testing.assert_allclose(back[..., 1, :], w + THUMB_CMC_FRACTION * (mcp - w), atol=1e-6)
    assert ARIA_NAMES[ARIA_TO_OURS[LANDMARK_INDEX["index_pip"]]] == "index_intermediate"
    assert ARIA_NAMES[ARIA_TO_OURS[LANDMARK_INDEX["thumb_mcp"]]] == "thumb_intermediate"
    assert ARIA_NAMES[ARIA_TO_OURS[LANDMARK_INDEX["pinky_tip"]]] == "pinky_fingertip"
    assert ARIA_TO_OURS[LANDMARK_INDEX["thumb_cmc"]] == -1
    assert OURS_TO_ARIA[ARIA_NAMES.index("palm_center")] == -1
    with pytest.raises(ValueError):
        aria_to_ours(np.zeros((20, 3)))


def test_wrist_frame_from_keypoints() -> None:
    kp = right_hand_keypoints(1)[0]
    T = wrist_pose_from_keypoints(kp, "right")
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-9)  # x distal, y thumb, z up
    np.testing.assert_allclose(T[:3, 3], kp[0])
    mirrored = kp * [1, -1, 1]  # a left hand, palm down: thumb toward -y
    T = wrist_pose_from_keypoints(mirrored, "left")
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-9)  # y toward the little finger


def test_camera_project_unproject() -> None:
    pts = np.array([[0.1, -0.05, 1.0], [0.0, 0.0, 2.0]])
    uv = CAMERA.project(pts)
    np.testing.assert_allclose(uv[1], [CAMERA.cx, CAMERA.cy])
    np.testing.assert_allclose(CAMERA.unproject(uv, pts[:, 2]), pts)
    assert np.isnan(CAMERA.project(np.array([0.0, 0.0, -1.0]))).all()
    with pytest.raises(ValueError, match="K"):
        CameraIntrinsics(W, H, np.zeros((3, 3)))


def test_video_helpers(tmp_path: Path) -> None:
    with VideoWriter(tmp_path / "v.mp4", 10.0, W, H) as v:
        for i in range(3):
            v.write(rgb_frame(i))
    assert count_frames(tmp_path / "v.mp4") == 3
    assert read_video(tmp_path / "v.mp4").shape == (3, H, W, 3)
    (tmp_path / "bad.mp4").write_bytes(b"\x00" * 100)
    with pytest.raises(EpisodeError, match="bad.mp4"):
        count_frames(tmp_path / "bad.mp4")
