# The simulated rig: a 2.4 m x 1.4 m hydroponic bed under a four-winch cable robot, a pan-tilt
# Dynamixel arm hanging from the base, a 640x480 RGB camera. Every backend is `sim`: the simulated
# devices speak the real protocols on ptys, so the real drivers run against them.
# Copy this file, set `backend: {kind: real, port: ...}` per device, and `rig config check` it.
name: sim-bed-1

cable:
  # Pulley exit points (world frame, metres; z up), winch order X, Y, Z, A.
  anchors_m:
    - [0.0, 0.0, 1.5]
    - [2.4, 0.0, 1.5]
    - [2.4, 1.4, 1.5]
    - [0.0, 1.4, 1.5]
  # Cable attachment points on the base (base frame, metres).
  attachments_m:
    - [-0.08, -0.08, 0.0]
    - [0.08, -0.08, 0.0]
    - [0.08, 0.08, 0.0]
    - [-0.08, 0.08, 0.0]
  drum_radius_m: 0.02
  counts_per_m: 80000
  base_mass_kg: 2.0
  min_tension_n: 1.5  # the tilted base at circle15deg round the outer plants leaves 1.8 N in its slackest cable
  max_tension_n: 150.0
  margin_m: 0.05
  max_speed_m_s: 0.10
  max_accel_m_s2: 0.20
  segment_m: 0.02
  home_xyz_m: [1.2, 0.7, 0.6]
  # Simulated devices share the CPU with the renderer, so their reply timeouts are generous;
  # on real hardware 0.5 s (winches) and 0.1 s (servos) are ample.
  backend: {kind: sim, baudrate: 115200, timeout_s: 2.0}
  # The winch controller's grbl settings (the simulator emulates these). The base is homed in its
  # parking fixture at home_xyz_m; stock grbl then reports MPos -homing_pulloff_mm
  # (force_set_origin: true for a build with HOMING_FORCE_SET_ORIGIN, MPos 0). Soft limits stay
  # off ($20=0): grbl's window [-max_travel, 0] only lets each cable pay out from its homed
  # length, and no parking pose of a four-cable robot has every cable at the short end of its
  # range over the bed; the workspace check (tensions, footprint) is done in software instead.
  # accel_mm_s2 sets the feed-hold stopping distance: 100 mm/s of cable runs on 25 mm.
  firmware:
    max_rate_mm_min: 12000
    accel_mm_s2: 200
    max_travel_mm: 2000
    homing_pulloff_mm: 1.0
    force_set_origin: false
    soft_limits: false
  # The base as a rigid body: an off-centre base is not moment-balanced level and settles tilted;
  # the statics compute that tilt from where the mass sits (base frame, metres).
  body:
    com_xyz_m: [0.0, 0.0, -0.15]  # centre of mass of the base (without the arm's moving part)
    arm_mass_kg: 0.4  # part of base_mass_kg that moves with the arm (at the camera)
    max_tilt_deg: 20.0  # refuse positions where the base would tilt more
    com_sigma_m: 0.02  # how well com_xyz_m is known per axis (by hand); widens the tags' prior sigmas

arm:
  joints:
    - {name: pan, id: 1, axis: [0, 0, 1], origin_xyz_m: [0, 0, -0.10], limits_deg: [-180, 180]}
    - {name: tilt, id: 2, axis: [0, 1, 0], origin_xyz_m: [0, 0, -0.05], limits_deg: [-30, 100]}
  camera_xyz_m: [0.06, 0.0, 0.0]
  camera_rpy_deg: [0.0, 0.0, 0.0]
  profile_velocity_deg_s: 90.0
  profile_acceleration_deg_s2: 360.0
  backend: {kind: sim, baudrate: 1000000, timeout_s: 0.5}

camera:
  width_px: 640
  height_px: 480
  K:
    - [560.0, 0.0, 319.5]
    - [0.0, 560.0, 239.5]
    - [0.0, 0.0, 1.0]
  dist: [-0.08, 0.02, 0.0, 0.0, 0.0]
  backend: {kind: sim}

plants:
  - {id: plant1, xyz_m: [1.2, 0.7, 0.0]}
  - {id: plant2, xyz_m: [0.75, 0.7, 0.0]}
  - {id: plant3, xyz_m: [1.65, 0.7, 0.0]}

capture:
  settle_s: 0.2
  image_format: png

sim:
  seed: 0
  time_scale: 20.0
  cable_encoder_noise_mm: 0.0
  servo_encoder_noise_counts: 0.0
  image_noise_sigma: 2.0
  # Hidden truth of the simulated base (the model does not know these): offsets of its real centre
  # of mass (base frame) and anchors (world frame) from the values above, and its drum scale.
  true_com_offset_m: [0.0, 0.0, 0.0]
  true_anchor_offsets_m: [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
  true_drum_scale: 1.0
