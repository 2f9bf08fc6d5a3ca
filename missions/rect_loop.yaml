# Paper Figure 16: a rectangular loop of a little more than 10 m inside 3.5 x 2 x 1 m,
# split into waypoints with a realign stop every 0.4 m travelled, then landing.
name: rect_loop
seed: 5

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

geofence: {x_m: [-1.0, 4.5], y_m: [-1.0, 3.0], max_height_m: 2.5}

world:
  boxes:
    # A crate inside the loop and a step beside its first side: the map is not one plane.
    - {min_m: [1.5, 0.7], max_m: [2.2, 1.3], height_m: 0.5}
    - {min_m: [2.6, 0.45], max_m: [3.0, 0.75], height_m: 0.2}

mission:
  takeoff_height_m: 0.8
  cruise_speed_m_s: 0.15
  waypoints:
    - {xy_m: [1.0, 0.0], height_m: 0.8}
    - {xy_m: [2.0, 0.0], height_m: 1.0}
    - {xy_m: [3.5, 0.0], height_m: 1.2}
    - {xy_m: [3.5, 1.0], height_m: 1.5}
    - {xy_m: [3.5, 2.0], height_m: 1.8}
    - {xy_m: [2.5, 2.0], height_m: 1.8}
    - {xy_m: [1.0, 2.0], height_m: 1.5}
    - {xy_m: [0.0, 2.0], height_m: 1.2}
    - {xy_m: [0.0, 1.0], height_m: 1.0}
    - {xy_m: [0.0, 0.0], height_m: 0.8}
  land: true
