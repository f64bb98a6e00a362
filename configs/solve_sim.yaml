# The paper's simulation-only setting (TACO): object trajectories directly available, no
# domain randomisation, human-mimic and smoothness off. These are the defaults; the file
# states them so that a run can name its setting explicitly.
#   egoengine solve EPISODE --config configs/solve_sim.yaml
solve:
  objective:
    c_threshold: 1.0
    lambda_p_per_m2: 400.0        # (C / 0.05 m)^2
    lambda_r_per_rad2: 1.0        # (C / 1.0 rad)^2
    contact_bonus: 1.0
    mimic_pos_weight_per_m2: 0.0
    mimic_rot_weight_per_rad2: 0.0
    mimic_joint_weight_per_rad2: 0.0
    smoothness_weight_per_rad2: 0.0
  domain_randomization:
    rollouts: 1
