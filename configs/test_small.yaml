# Small, fast preset for tests: tiny frames and a short preview. Everything else is default.
synth:
  width: 160
  height: 120
  preview_frames: 6
