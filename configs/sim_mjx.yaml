# For the MJX rollout backend (GPU workers): primitive object collision (oriented boxes per
# mesh component), no finger-finger contacts, fewer solver iterations. MJX compiles convex
# meshes slowly: on the 2-core development machine one 4-sample rollout of the mustard
# scene compiled in 126 s with 16-vertex hulls and 83 s with boxes (docs/benchmarks.md).
#   egoengine solve EPISODE --config configs/sim_mjx.yaml solve.backend=warp   (or mjx, auto)
sim:
  collision: box
  robot_self_collision: false
  solver_iterations: 4
  ls_iterations: 8
  contacts: solver  # only hand-object, hand-table, object-table/-scenery/-object: 128 MJX contacts, not 192
