# Fault-injected missions: each case flies one base mission with one fault drawn from the list below,
# on a backend drawn by weight and a ground drawn from `grounds`. Case ids 0-999 fly the motion-capture
# estimator, 1000-1299 the ptam estimator (`executive campaign FILE --estimator ptam` flies only those).
# Camera and ground faults, and the mapper's death, only apply to ptam (mocap does not use the camera).
# Times are simulated seconds from the start of the run (takeoff begins at 0.5 s).
name: faults
seed: 2026

missions:
  - {path: ../emav_window.yaml}
  - {path: ../hover_60s.yaml}
  - {path: ../rect_loop.yaml}

estimators:
  - {name: mocap, cases: 1000}
  - {name: ptam, cases: 300}

backends:
  - {name: sim, weight: 8}
  - {name: asctec, weight: 1}
  - {name: mavlink, weight: 1}

grounds: [mosaic, gravel, grass, brick]

faults:
  # the camera and the ground it sees
  - {kind: camera_blackout, start_s: [5, 25], duration_s: [0.1, 5.0], estimators: [ptam]}
  - {kind: occlusion, start_s: [5, 25], duration_s: [1.0, 10.0], magnitude: [0.2, 0.8], estimators: [ptam]}
  - {kind: brightness, label: brightness_short, start_s: [5, 25], duration_s: [0.2, 3.0], magnitude: [0.3, 3.0],
     log_scale: true, estimators: [ptam]}
  - {kind: brightness, label: brightness_lasting, start_s: [5, 25], magnitude: [0.3, 3.0], log_scale: true,
     estimators: [ptam]}
  - {kind: textureless_region, start_s: null, magnitude: [0.5, 3.0], estimators: [ptam]}
  - {kind: checker_region, start_s: null, magnitude: [0.5, 3.0], cell_m: 0.1, estimators: [ptam]}
  # the air and the inertial sensors
  - {kind: gusts, start_s: [5, 25], duration_s: [2.0, 10.0], magnitude: [0.5, 2.0]}
  - {kind: imu_accel_bias, start_s: [5, 25], magnitude: [0.05, 0.5], axis: random}
  - {kind: imu_accel_bias, label: imu_accel_bias_z, start_s: [5, 25], magnitude: [0.05, 0.5], axis: z}
  - {kind: imu_gyro_bias, start_s: [5, 25], magnitude: [0.005, 0.05], axis: random}
  # the link to the vehicle and the estimator
  - {kind: link_drop, start_s: [5, 25], duration_s: [0.1, 5.0]}
  - {kind: pose_delay, start_s: [5, 25], duration_s: [0.5, 5.0], magnitude: [0.02, 0.3]}
  - {kind: estimator_exception, start_s: [5, 25], duration_s: [0.05, 3.0]}
  - {kind: mapper_death, start_s: [5, 30], estimators: [ptam]}
