# EMAV'09 indoor task (paper Sections 2 and 9): take off blind from a known patch,
# approach a small building, pass through its 1 m circular window, land inside.
# Frames: x forward towards the building, y to the right, heights above the ground.
name: emav_window
seed: 7

vehicle:
  mass_kg: 1.2
  attitude_omega_rad_s: 15.92
  attitude_damping: 1.22
  loop_delay_s: 0.0806

backend:
  name: sim
  params:
    # Sensors as real as the paper's: a 150 deg fisheye, blur, auto-exposure, a datasheet IMU with rotor vibration,
    # a camera-IMU time offset (hal/simparams.py: IMU_PROFILES, CAMERA_PROFILES); `ideal` is the clean world.
    sensors: realistic
    physics_rate_hz: 600
    camera: {rate_hz: 30, width: 752, height: 480}
    wind: {mean_m_s: [0.0, 0.0, 0.0], gust_std_m_s: 0.3, gust_tau_s: 1.5}

# The product navigates on vision: the PTAM-like estimator from the camera and IMU. Motion capture
# (`--estimator mocap`) is the reference to compare against.
estimator:
  name: ptam

controller:
  name: lqg

world:
  ground: {texture: mosaic, x_min_m: -3.0, y_min_m: -6.0, size_m: 12.0}
  walls:
    # The building: front wall with the window, two side walls, a back wall.
    - start_m: [3.0, -2.0]
      end_m: [3.0, 2.0]
      height_m: 2.5
      openings: [{center_along_m: 2.0, center_height_m: 1.0, diameter_m: 1.0}]
    - {start_m: [3.0, -2.0], end_m: [7.0, -2.0], height_m: 2.5}
    - {start_m: [3.0, 2.0], end_m: [7.0, 2.0], height_m: 2.5}
    - {start_m: [7.0, -2.0], end_m: [7.0, 2.0], height_m: 2.5}
  boxes:
    # Crates in the hall, beside the path and over a metre from the takeoff pad (a blind takeoff drifts): the
    # camera sees them, so the map is not one plane.
    - {min_m: [0.9, 0.8], max_m: [1.4, 1.25], height_m: 0.4}
    - {min_m: [1.6, -1.4], max_m: [2.4, -0.7], height_m: 0.25}

mission:
  takeoff_height_m: 1.0
  waypoints:
    - {xy_m: [1.0, 0.0], height_m: 1.0}
    - {xy_m: [1.7, 0.0], height_m: 1.0}  # the realign stop before the window: 1 m of room to the wall
    - {xy_m: [3.8, 0.0], height_m: 1.0}
    - {xy_m: [4.6, 0.0], height_m: 1.0}
  land: true
