# The paper's real-robot transfer setting (appendix "Domain randomization"), for object
# trajectories extracted from real egocentric videos: looser thresholds, human-mimic on the
# floating base, smoothness, 8 randomised rollouts. Everything else: default.yaml.
#   egoengine solve EPISODE --config configs/solve_real.yaml
solve:
  objective:
    c_threshold: 1.0
    lambda_p_per_m2: 156.25       # (C / 0.08 m)^2
    lambda_r_per_rad2: 0.16       # (C / 2.5 rad)^2
    contact_bonus: 2.0
    mimic_pos_weight_per_m2: 0.2  # base position
    mimic_rot_weight_per_rad2: 1.0  # base rotation
    mimic_joint_weight_per_rad2: 0.0
    smoothness_weight_per_rad2: 0.8
  mpc:
    noise_pos_m: 0.045
    noise_rot_rad: 1.0
    noise_joint_rad: 0.8
  domain_randomization:
    rollouts: 8
    pair_margin_m: [-0.005, 0.005]
    workspace_xy_m: [-0.015, 0.015]
    mass_scale: [0.8, 1.2]
