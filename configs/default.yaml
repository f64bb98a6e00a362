# EgoEngine default configuration: every value written out, equal to the model defaults
# (engine/config/models.py). Units are in the key names: _m metres, _deg degrees.
# Override any key on the command line with dotted keys, e.g. `synth.width=320`.

synth:                          # the synthetic egocentric world (engine/synth)
  # --- head camera (undistorted pinhole, OpenCV axes) ---
  width: 640                    # image width in pixels (even, 32..4096)
  height: 480                   # image height in pixels (even, 32..4096)
  hfov_deg: 74.0                # horizontal field of view in degrees (10..170)
  fps: 30.0                     # frames per second of the rendered videos
  # --- physics ---
  substeps: 16                  # MuJoCo steps per video frame (>= 1)
  # --- sensors ---
  stereo_baseline_m: 0.06       # right-camera offset along the left camera's x axis
  keypoint_noise_m: 0.005       # std of Gaussian noise on the written hand keypoints
  # --- randomisation: uniform over [lo, hi] per episode ---
  hand_length_range_m: [0.17, 0.21]   # wrist to middle fingertip
  table_height_range_m: [0.70, 0.76]  # table top above the floor
  eye_height_range_m: [1.20, 1.30]    # head camera above the floor
  # --- outputs ---
  write_depth: true             # write depth/ (uint16 PNG per frame)
  write_stereo: true            # write stereo_right.mp4
  preview: true                 # write a small preview (contact sheet + video)
  preview_frames: 12            # frames shown in the preview contact sheet (>= 1)
  preview_video_width: 480      # width of the preview video in pixels (even)
