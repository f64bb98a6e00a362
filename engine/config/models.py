"""Pydantic models of the engine configuration: one section per engine layer.

Units are in the field names (``_m`` metres, ``_deg`` degrees, ``_rad`` radians). Code works
in radians; a ``_deg`` field is converted once, by the property named ``..._rad``.
Unknown keys are rejected everywhere (``extra="forbid"``) so a typo never passes silently.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import (AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field,
                      StrictBool, StrictFloat, StrictInt)

#: Every config model rejects unknown keys. Fields use Strict types: no "1" -> 1 coercion.
SECTION_CONFIG = ConfigDict(extra="forbid")


def _even(v: int) -> int:
    """Reject odd values (video encoders need even frame sizes)."""
    if v % 2:
        raise ValueError(f"must be even, got {v}")
    return v


def _pair(v: Any) -> Any:
    """Accept a YAML list / tuple of exactly two items as ``(lo, hi)``."""
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ValueError(f"expected a list [lo, hi] of two numbers, got {v!r}")
    return tuple(v)


def _triple(v: Any) -> Any:
    """Accept a YAML list / tuple of exactly three items as ``(x, y, z)``."""
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ValueError(f"expected a list [x, y, z] of three numbers, got {v!r}")
    return tuple(v)


def _ordered(v: tuple[float, float]) -> tuple[float, float]:
    """Reject ``lo > hi``."""
    lo, hi = v
    if lo > hi:
        raise ValueError(f"range must satisfy lo <= hi, got [{lo}, {hi}]")
    return v


PositiveM = Annotated[StrictFloat, Field(gt=0, allow_inf_nan=False)]
#: A closed interval ``(lo, hi)`` of positive lengths in metres, sampled uniformly.
RangeM = Annotated[tuple[PositiveM, PositiveM], BeforeValidator(_pair), AfterValidator(_ordered)]
#: An even image dimension in pixels.
EvenPx = Annotated[StrictInt, Field(ge=32, le=4096), AfterValidator(_even)]


class SynthConfig(BaseModel):
    """The synthetic egocentric world: camera, simulation rate, randomisation, outputs."""

    model_config = SECTION_CONFIG

    width: EvenPx = 640
    height: EvenPx = 480
    hfov_deg: Annotated[StrictFloat, Field(ge=10, le=170)] = 74.0
    fps: Annotated[StrictFloat, Field(gt=0, allow_inf_nan=False)] = 30.0
    substeps: Annotated[StrictInt, Field(ge=1)] = 16
    stereo_baseline_m: PositiveM = 0.06
    keypoint_noise_m: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 0.005
    # hand-track model of hands.npz (engine/synth/generate.py, docs/synthetic_world.md):
    # "iid" = keypoint_noise_m i.i.d. noise, never missing; "realistic" = as a head-camera
    # tracker (Aria MPS) gives them: dropout bursts (confidence -1, NaN), noise growing with
    # occlusion, a rigid per-frame wrist jitter
    hand_tracks: Literal["iid", "realistic"] = "iid"
    # per-frame probability that a dropout burst starts (hand tracked in the frame before)
    track_dropout_rate: Annotated[StrictFloat, Field(ge=0, le=1)] = 0.03
    # ... multiplied by (1 + track_occlusion_dropout_gain * occluded fraction)
    track_occlusion_dropout_gain: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 4.0
    # burst length in frames: 1 + geometric, mean track_dropout_mean_frames, at most max
    track_dropout_mean_frames: Annotated[StrictFloat, Field(ge=1, allow_inf_nan=False)] = 3.0
    track_dropout_max_frames: Annotated[StrictInt, Field(ge=1)] = 8
    # keypoint RMS error keypoint_noise_m * (1 + gain * occluded fraction of the landmarks)
    track_occlusion_noise_gain: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 2.0
    # rigid per-frame jitter of the whole hand about the wrist (RMS, 3-D)
    track_wrist_jitter_m: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 0.004
    track_wrist_jitter_rad: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 0.03
    hand_length_range_m: RangeM = (0.17, 0.21)
    table_height_range_m: RangeM = (0.70, 0.76)
    eye_height_range_m: RangeM = (1.20, 1.30)
    write_depth: StrictBool = True
    write_stereo: StrictBool = True
    # the room: "plain" (no walls, two-tone checker / gradient / flat table, flat floor
    # and skin) or "textured" (walls and ceiling 2-4 m away, wood table, textured floor,
    # wall paint, fabric sleeve, skin; docs/synthetic_world.md)
    room: Literal["plain", "textured"] = "plain"
    # codec of the stereo right view: "mp4v" (stereo_right.mp4, lossy like rgb.mp4) or
    # "ffv1" (stereo_right.mkv, lossless, as an Aria recording's raw SLAM frames)
    stereo_codec: Literal["mp4v", "ffv1"] = "mp4v"
    # given object poses (like a mocap dataset, e.g. TACO) besides the ground truth
    write_object_poses: StrictBool = False
    preview: StrictBool = True
    preview_frames: Annotated[StrictInt, Field(ge=1)] = 12
    preview_video_width: EvenPx = 480

    @property
    def hfov_rad(self) -> float:
        """Horizontal field of view in radians."""
        return math.radians(self.hfov_deg)


class TwinConfig(BaseModel):
    """The digital twin (engine/twin): depth source, arm/hand mask, object tracking,
    scene→simulator alignment. Model-free backends by default (docs/twin.md)."""

    model_config = SECTION_CONFIG

    # --- depth ---
    depth_source: Literal["auto", "given", "stereo", "stereo_dense",
                          "foundation_stereo"] = "auto"
    stereo_min_depth_m: PositiveM = 0.25
    stereo_block_size: Annotated[StrictInt, Field(ge=1, le=15)] = 5
    stereo_median_px: Annotated[StrictInt, Field(ge=0, le=9)] = 5
    # stereo_dense: colour scale of the fill's links (grey levels) and the least
    # support a filled pixel needs (0..1; below: no depth)
    stereo_fill_sigma: Annotated[StrictFloat, Field(gt=0, allow_inf_nan=False)] = 6.0
    stereo_fill_min_support: Annotated[StrictFloat, Field(ge=0, le=1)] = 0.6
    # backends with a per-pixel confidence (stereo_dense): the table-plane fit and the
    # object ICP use only pixels of at least this confidence (1.0 = stereo matches);
    # ICP falls back to all depth (the fill) in a frame where matches are too few
    fit_min_confidence: Annotated[StrictFloat, Field(ge=0, le=1)] = 1.0
    # --- arm/hand mask ---
    hand_mask_backend: Literal["keypoints", "sam2"] = "keypoints"
    finger_radius_m: PositiveM = 0.010
    palm_radius_m: PositiveM = 0.014
    forearm_radius_m: PositiveM = 0.034
    forearm_length_m: PositiveM = 0.40
    mask_depth_band_m: PositiveM = 0.15
    # --- object tracking ---
    object_tracker: Literal["icp", "foundation_pose"] = "icp"
    icp_iterations: Annotated[StrictInt, Field(ge=1, le=200)] = 20
    icp_gate_m: PositiveM = 0.03
    icp_max_residual_m: PositiveM = 0.006
    min_object_points: Annotated[StrictInt, Field(ge=3)] = 40
    init_yaw_hypotheses: Annotated[StrictInt, Field(ge=1, le=72)] = 12
    # --- alignment (paper's TACO rule as fallback) ---
    table_ransac_iterations: Annotated[StrictInt, Field(ge=10)] = 300
    table_inlier_m: PositiveM = 0.006
    robot_base_distance_m: PositiveM = 0.6
    fallback_table_height_m: PositiveM = 0.72


class RetargetConfig(BaseModel):
    """Human → XHand retargeting with mink (engine/retarget, docs/retarget.md).

    Costs are mink task costs: position costs per metre, orientation costs per radian,
    posture cost per radian; only their ratios matter."""

    model_config = SECTION_CONFIG

    # --- losses (paper: L_tip + lambda_w * L_wrist) ---
    tip_position_cost: Annotated[StrictFloat, Field(gt=0, allow_inf_nan=False)] = 1.0
    wrist_orientation_weight: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 1.0
    wrist_position_cost: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 1.0
    posture_cost: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 0.01
    wrist_offset_m: Annotated[tuple[StrictFloat, StrictFloat, StrictFloat],
                              BeforeValidator(_triple)] = (0.0, 0.0, 0.0)
    # --- solver ---
    ik_iterations: Annotated[StrictInt, Field(ge=1, le=100)] = 4
    dt_s: Annotated[StrictFloat, Field(gt=0, allow_inf_nan=False)] = 0.05
    damping: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 0.01
    solver: Literal["daqp"] = "daqp"  # qpsolvers backend of mink.solve_ik
    # --- finger self-collision (mink CollisionAvoidanceLimit) ---
    collision_min_distance_m: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 0.003
    collision_detection_distance_m: PositiveM = 0.02
    # --- tracking gaps ---
    max_gap_frames: Annotated[StrictInt, Field(ge=0)] = 5
    # --- outputs ---
    overlay_video: StrictBool = True  # overlay.mp4: human hand vs the retargeted XHand


NonNegFloat = Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)]
PositiveFloat = Annotated[StrictFloat, Field(gt=0, allow_inf_nan=False)]
#: A closed interval ``(lo, hi)`` of any floats (``lo <= hi``).
RangeF = Annotated[tuple[StrictFloat, StrictFloat], BeforeValidator(_pair),
                   AfterValidator(_ordered)]


class SimConfig(BaseModel):
    """The simulated twin (engine/sim): physics rate, object collision and dynamics.

    Control runs at the episode's frame rate; each control step is ``substeps`` physics
    steps (timestep = 1 / (fps × substeps) seconds)."""

    model_config = SECTION_CONFIG

    substeps: Annotated[StrictInt, Field(ge=1, le=100)] = 10
    solver_iterations: Annotated[StrictInt, Field(ge=1, le=200)] = 20
    ls_iterations: Annotated[StrictInt, Field(ge=1, le=200)] = 10
    # --- object collision geometry, per connected mesh component: its convex hull, or
    # its oriented bounding box (a primitive: MJX compiles boxes far faster than meshes)
    collision: Literal["hull", "box"] = "hull"
    max_hull_vertices: Annotated[StrictInt, Field(ge=8, le=512)] = 48
    # --- object dynamics (unknown from a video: configurable) ---
    object_density_kg_m3: PositiveFloat = 600.0
    object_friction: PositiveFloat = 0.9
    table_friction: PositiveFloat = 0.8
    # --- which objects move, and how (from the reference object trajectories) ---
    static_motion_m: NonNegFloat = 0.005
    static_rotation_deg: NonNegFloat = 2.0
    articulation: Literal["auto", "free"] = "auto"
    slide_damping_n_s_m: NonNegFloat = 6.0
    slide_frictionloss_n: NonNegFloat = 1.5
    table_margin_m: PositiveM = 0.15
    robot_self_collision: StrictBool = True  # finger-finger contacts (off: faster MJX)
    # "all": every geom pair whose bits match collides (floor, scenery, fingers on the
    # table); "solver": only the pairs the objective needs — hand-tracked object, hand-table,
    # tracked object-table / -scenery / -object — no floor, no finger-finger (MJX allocates
    # contacts for every candidate pair, so this shrinks its constraint problem)
    contacts: Literal["all", "solver"] = "all"
    cone: Literal["elliptic", "pyramidal"] = "elliptic"  # friction cone (MJX: pyramidal is cheaper)


class ObjectiveConfig(BaseModel):
    """The paper's objective (appendix "Reward design"). e_t = sqrt(λ_p e_p² + λ_R e_R²)
    over the tracked objects (the worst object counts); a rollout terminates at e_t > C;
    r_obj = C − e_t. Auxiliary terms are used by the optimiser only, never in the metrics."""

    model_config = SECTION_CONFIG

    c_threshold: PositiveFloat = 1.0
    lambda_p_per_m2: PositiveFloat = 400.0  # C / 0.05 m, squared: 5 cm alone terminates
    lambda_r_per_rad2: PositiveFloat = 1.0  # C / 1.0 rad, squared
    track_objects: Literal["moving", "task"] = "moving"
    contact_bonus: NonNegFloat = 1.0  # thumb + one other finger on a tracked object
    smoothness_weight_per_rad2: NonNegFloat = 0.0  # ‖a_t − a_{t−1}‖²
    mimic_pos_weight_per_m2: NonNegFloat = 0.0  # β_x
    mimic_rot_weight_per_rad2: NonNegFloat = 0.0  # β_R
    mimic_joint_weight_per_rad2: NonNegFloat = 0.0  # β_q
    lift_weight_per_m: NonNegFloat = 5.0  # λ_z, applied when the reference lifts the object
    lift_min_ref_m: PositiveM = 0.03
    # rotation error modulo the object's symmetry, detected on its mesh with this tolerance
    # (fraction of the mesh diagonal; 0 = never symmetric)
    symmetry_tolerance_frac: NonNegFloat = 0.03
    # reference frames whose twin confidence (tracked objects: fit support × agreement ×
    # residual; given poses: 1) is below this are interpolated from the confident frames
    # around them (docs/decisions.md); 0 = use every frame as tracked
    reference_min_confidence: Annotated[StrictFloat, Field(ge=0, le=1)] = 0.3

    def thresholds(self) -> tuple[float, float]:
        """(position m, rotation rad) at which one error alone reaches C."""
        c = self.c_threshold
        return c / math.sqrt(self.lambda_p_per_m2), c / math.sqrt(self.lambda_r_per_rad2)


class MPCConfig(BaseModel):
    """Sampling MPC around the reference (SPIDER-style): ``samples`` control sequences per
    iteration (the nominal included), noise on ``knots`` knots linearly interpolated over
    the window, annealed by ``anneal`` per iteration, softmax-weighted update."""

    model_config = SECTION_CONFIG

    samples: Annotated[StrictInt, Field(ge=2, le=65536)] = 32
    iterations: Annotated[StrictInt, Field(ge=1, le=200)] = 6
    knots: Annotated[StrictInt, Field(ge=2, le=64)] = 5
    noise_pos_m: NonNegFloat = 0.01
    noise_rot_rad: NonNegFloat = 0.10
    noise_joint_rad: NonNegFloat = 0.30
    anneal: Annotated[StrictFloat, Field(gt=0, le=1, allow_inf_nan=False)] = 0.7
    temperature: PositiveFloat = 0.1  # of the score, normalised by its spread
    early_stop_improvement: NonNegFloat = 0.001
    seed: StrictInt = 0


class RLConfig(BaseModel):
    """Residual PPO per window (brax's PPO networks and loss): ``envs`` parallel rollouts
    of the window from the chunk's start state for ``iterations`` PPO iterations; the
    policy outputs a residual in [-1, 1] per actuator, scaled by ``residual_scale`` × the
    MPC noise (metres / radians) and added to the nominal controls."""

    model_config = SECTION_CONFIG

    envs: Annotated[StrictInt, Field(ge=2, le=65536)] = 64
    iterations: Annotated[StrictInt, Field(ge=1, le=10000)] = 12
    epochs: Annotated[StrictInt, Field(ge=1, le=64)] = 4
    minibatches: Annotated[StrictInt, Field(ge=1, le=256)] = 4
    hidden: tuple[Annotated[StrictInt, Field(ge=1, le=4096)], ...] = (64, 64)
    learning_rate: PositiveFloat = 1e-3
    entropy_cost: NonNegFloat = 1e-3
    discount: Annotated[StrictFloat, Field(gt=0, le=1)] = 0.97
    gae_lambda: Annotated[StrictFloat, Field(gt=0, le=1)] = 0.95
    clipping_epsilon: PositiveFloat = 0.2
    init_noise_std: PositiveFloat = 0.5
    residual_scale: PositiveFloat = 1.0
    # the policy acts every ``action_repeat`` control steps and its residual is held in
    # between: exploration correlated over that many steps (MPC's knot noise is smooth)
    action_repeat: Annotated[StrictInt, Field(ge=1, le=64)] = 10
    early_stop: StrictBool = True  # stop once a sampled window is feasible and stops improving
    seed: StrictInt = 0


class DomainRandConfig(BaseModel):
    """Randomised copies each sample is scored on (mean score); ``rollouts: 1`` = off."""

    model_config = SECTION_CONFIG

    rollouts: Annotated[StrictInt, Field(ge=1, le=256)] = 1
    pair_margin_m: RangeF = (0.0, 0.0)
    workspace_xy_m: RangeF = (0.0, 0.0)
    mass_scale: RangeF = (1.0, 1.0)


class SolveConfig(BaseModel):
    """The solver (engine/solve): mode, chunking, rollout backend, objective, MPC, DR."""

    model_config = SECTION_CONFIG

    mode: Literal["replay", "mpc", "rl", "adaptive"] = "mpc"
    # auto: warp on a CUDA GPU with warp-lang, else mjx on a GPU, else cpu (and says so);
    # cpu on a GPU too while the solver's rollout batch is below gpu_min_batch
    backend: Literal["cpu", "mjx", "warp", "auto"] = "auto"
    gpu_min_batch: Annotated[StrictInt, Field(ge=1)] = 1024
    threads: Annotated[StrictInt, Field(ge=0, le=512)] = 0  # CPU backend; 0 = all cores
    chunk_steps: Annotated[StrictInt, Field(ge=1, le=1000)] = 20
    window_chunks: Annotated[StrictInt, Field(ge=1, le=8)] = 2
    objective: ObjectiveConfig = Field(default_factory=ObjectiveConfig)
    mpc: MPCConfig = Field(default_factory=MPCConfig)
    rl: RLConfig = Field(default_factory=RLConfig)
    backtrack: StrictBool = True  # adaptive: an infeasible chunk redoes the previous one a mode up
    # when a chunk is infeasible and the previous one was already at the top of its ladder
    # (adaptive: at RL; MPC / RL: always, if the chunk would end the episode), redo the
    # previous one with new random draws (adaptive: MPC, then RL; MPC: MPC; RL: a fresh
    # agent) at most this many times per episode; 0 gives the paper's one-pass MPC / RL
    retries: Annotated[StrictInt, Field(ge=0, le=100)] = 3
    # adaptive: a cheaper mode's plan is accepted when its worst e_t over the window is at
    # most adaptive_margin × C (1.0: any feasible plan; lower: keep a margin for later chunks)
    adaptive_margin: Annotated[StrictFloat, Field(gt=0, le=1, allow_inf_nan=False)] = 1.0
    # adaptive: a cheaper plan must also grip where the reference moves the object
    adaptive_require_grip: StrictBool = True
    domain_randomization: DomainRandConfig = Field(default_factory=DomainRandConfig)
    preview: StrictBool = True
    preview_width: EvenPx = 480


class VisualConfig(BaseModel):
    """The visual branch (engine/visual): human removal, robot render, blending, FD."""

    model_config = SECTION_CONFIG

    dilate_px: Annotated[StrictInt, Field(ge=0, le=64)] = 4  # grow the arm/hand mask
    # propagate: background from other frames (depth + camera poses), then OpenCV;
    # opencv: per-frame OpenCV only; or a registered / module:callable learned inpainter
    inpainter: str = "propagate"
    propagate_sources: Annotated[StrictInt, Field(ge=0, le=64)] = 10  # frames tried per frame
    propagate_max_offset: Annotated[StrictInt, Field(ge=1)] = 128  # frames
    depth_tolerance_m: Annotated[StrictFloat, Field(gt=0)] = 0.01
    opencv_radius_px: Annotated[StrictInt, Field(ge=1, le=32)] = 3
    opencv_method: Literal["telea", "ns"] = "telea"
    # visible-robot mask: segmentation = one geom-id pass; differential = the paper's two
    # colour passes (robot hidden / shown, objects opaque in both), mask = difference > 0
    mask_method: Literal["segmentation", "differential"] = "segmentation"
    feather_px: Annotated[StrictFloat, Field(ge=0)] = 0.0  # Gaussian sigma of the mask edge
    fd_encoder: Literal["resnet18", "pixels"] = "resnet18"
    fd_weights: str | None = None  # torchvision-layout ResNet-18 state dict (.pth); None: seeded
    fd_image_px: Annotated[StrictInt, Field(ge=32, le=512)] = 112  # encoder input size
    preview: StrictBool = True  # write side_by_side.mp4
    measure: StrictBool = True  # synthetic episodes: metrics against the world's truth


class StoreConfig(BaseModel):
    """The dataset store the commit stage writes (engine/store)."""

    model_config = SECTION_CONFIG

    # a folder or an fsspec URL (s3://bucket/prefix); None: the convert flow's work folder
    # (the store and the stage artifacts in one folder)
    url: str | None = None


def _known_robot(name: str) -> str:
    from engine.robots.registry import names  # the registry (engine.robots) knows the hands
    if name not in names():
        raise ValueError(f"unknown robot {name!r} (known: {', '.join(names())})")
    return name


class RobotConfig(BaseModel):
    """The robot hand the demonstrations are made for (engine/robots, docs/robots.md)."""

    model_config = SECTION_CONFIG

    name: Annotated[str, AfterValidator(_known_robot)] = "xhand"  # xhand | leap


class EngineConfig(BaseModel):
    """The whole configuration: one field per section. Adding a section is one line here."""

    model_config = SECTION_CONFIG

    robot: RobotConfig = Field(default_factory=RobotConfig)
    synth: SynthConfig = Field(default_factory=SynthConfig)
    twin: TwinConfig = Field(default_factory=TwinConfig)
    retarget: RetargetConfig = Field(default_factory=RetargetConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    solve: SolveConfig = Field(default_factory=SolveConfig)
    visual: VisualConfig = Field(default_factory=VisualConfig)
    store: StoreConfig = Field(default_factory=StoreConfig)
