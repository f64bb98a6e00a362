"""The canonical human episode: on-disk format, writer, reader and validation.

One folder per video; world frame z-up, metres, right-handed; poses are 4x4 ``T_world_x``
float64. See docs/formats.md ("Human episode (input contract)").
"""

from .camera import CameraIntrinsics
from .errors import WHOLE_FILE, EpisodeError, Problem, format_problems
from .hands import HandTracks, slot, wrist_pose_from_keypoints
from .landmarks import (ARIA_NAMES, ARIA_TO_OURS, LANDMARK_INDEX, LANDMARK_NAMES,
                        MEDIAPIPE_NAMES, MEDIAPIPE_TO_OURS, NUM_LANDMARKS, OURS_TO_ARIA,
                        THUMB_CMC_FRACTION, aria_to_ours, mediapipe_to_ours)
from .meta import HAND_SLOTS, SCHEMA_VERSION, DepthSpec, EpisodeMeta, ObjectSpec, StereoSpec
from .reader import Episode, read_episode
from .validate import validate_episode
from .video import (H264Writer, PreviewWriter, VideoReader, VideoWriter, count_frames, iter_video,
                    read_video, write_preview)
from .writer import EpisodeWriter

__all__ = [
    "ARIA_NAMES", "ARIA_TO_OURS", "HAND_SLOTS", "LANDMARK_INDEX", "LANDMARK_NAMES",
    "MEDIAPIPE_NAMES", "MEDIAPIPE_TO_OURS", "NUM_LANDMARKS", "OURS_TO_ARIA", "SCHEMA_VERSION",
    "THUMB_CMC_FRACTION", "WHOLE_FILE",
    "CameraIntrinsics", "DepthSpec", "Episode", "EpisodeError", "EpisodeMeta", "EpisodeWriter",
    "H264Writer", "HandTracks", "ObjectSpec", "PreviewWriter", "Problem", "StereoSpec", "VideoReader",
    "VideoWriter",
    "aria_to_ours", "count_frames", "format_problems", "iter_video", "mediapipe_to_ours",
    "read_episode", "read_video", "slot", "validate_episode", "wrist_pose_from_keypoints",
    "write_preview",
]
