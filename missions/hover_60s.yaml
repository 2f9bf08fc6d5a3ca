# Paper Figure 12: hover for 60 s at 1 m over the takeoff patch, then land.
# Disturbances: seeded wind gusts (0.3 m/s std, 1.5 s correlation) and the motion-capture
# estimator's SLAM-like noise, delay and rate jitter.
name: hover_60s
seed: 11

backend:
  name: sim
  params:
    # Sensors as real as the paper's: a 150 deg fisheye, blur, auto-exposure, a datasheet IMU with rotor vibration,
    # a camera-IMU time offset (hal/simparams.py: IMU_PROFILES, CAMERA_PROFILES); `ideal` is the clean world.
    sensors: realistic
    wind: {mean_m_s: [0.0, 0.0, 0.0], gust_std_m_s: 0.3, gust_tau_s: 1.5}

# The product navigates on vision: the PTAM-like estimator from the camera and IMU. Motion capture
# (`--estimator mocap`) is the reference to compare against.
estimator:
  name: ptam

controller:
  name: lqg

mission:
  takeoff_height_m: 1.0
  waypoints:
    - {xy_m: [0.0, 0.0], height_m: 1.0, dwell_s: 60.0, timeout_s: 90.0}
  land: true
