# Hardware interface of the exoskeleton (atp_warp.hw): the one source of truth for CAN buses and IDs, frame
# layouts, limits, watchdog and rates. Read by atp_warp.hw.hwconfig.load_hw(); checked before every start by
# atp_warp.hw.safety.startup_checks (one error line, exit 2, when anything here is not sane).
#
# Paper (Experiments): J1, J2 direct-drive modules (RJSIIT-17-RevB2 / -RevB5); J3..J5 AK80-64 motors in MIT mode
# driving cable SEAs; joint encoders 3590S-2-104L (rotation joints J3, J5) and QY2204-SSI (elbow J4); joint
# torque sensors TK17-191151; IMUs at 200 Hz; control at 1 kHz, CAN at 1 kHz.
#
# The AK80-64 frames are fixed by CubeMars (atp_warp/hw/ak80.py). Everything else below is a frame layout in
# the YAML codec (atp_warp/hw/yaml_codec.py): THIS IS WHERE THE VENDORS' PROTOCOLS GO. The layouts shipped here
# are placeholders of the right shape (no vendor manual was at hand); the virtual device speaks them too.
#
# Three buses: at 1 kHz one 1 Mbit/s bus carries at most ~7 eight-byte frames per millisecond, and this arm
# exchanges ~15 per millisecond. startup_checks computes each bus's worst-case load (bit stuffing included)
# and refuses to start above max_load.

buses:
  arm:      {interface: socketcan, channel: can0, bitrate: 1000000}   # AK80-64 J3..J5
  shoulder: {interface: socketcan, channel: can1, bitrate: 1000000}   # direct-drive J1, J2 + IMU box
  sensors:  {interface: socketcan, channel: can2, bitrate: 1000000}   # torque sensors + joint encoders
max_load: 0.85              # refuse to start when a bus's worst-case load exceeds this fraction

rates:
  control_hz: 1000          # read -> update -> write cycle (the paper's 1 kHz)
  imu_hz: 200               # IMU samples; the torque reference runs on each fresh one
  refiner_hz: 100           # must match 1 / configs/refiner.yaml dt_s (checked)

loop:
  spin_s: 0.0003            # sleep until this long before each deadline, then busy-wait (sleep + spin)
  timer_slack_us: 1         # Linux timer slack of the loop while it runs (default 50 us: sleeps overshoot
                            # by ~85 us; 1 us: ~30 us median on the dev box); null = leave it
  switch_interval_s: 0.0001 # Python GIL switch interval during a run (default 5 ms would stall the loop)
  lane: process             # where the assistance stack (ATPPipeline: torque reference, intention predictor,
                            # anomaly score, refiner) runs: process (own core, the wall-clock default) | inline
  lane_nice: 0              # niceness of the lane's process (absolute, at least the loop's; never real-time):
                            # start the loop with `nice -n -10` or `chrt -f 80` and it wins its core over the
                            # lane, which keeps normal priority against everything else (docs/hw.md)
  lane_cpu: null            # pin the lane's process to this core (null: the scheduler's choice)
  cpu: null                 # pin the loop's process to this core (null: the scheduler's choice)
  nice: null                # niceness of the loop's thread while the loop runs (e.g. -10: it wins its core
                            # over other work; < 0 needs CAP_SYS_NICE); null = leave it. Real time: chrt
  gc_during_run: false      # false: gc.freeze() + gc.disable() while the loop runs (no collector pauses; the
                            # cycle allocates no reference cycles, hw_run.json reports what gc finds after)

assist:                     # the single-instance ATP stack behind the lane (atp_warp.hw.stack, docs/hw.md)
  models: trained           # intention predictor + anomaly score: trained (assets/intention, assets/anomaly;
                            # missing = start-up error) | standin (constant velocity, s = 0: explicit only)
  guidance: true            # anomaly-score guidance of the refiner (false: the paper's ablation)

watchdog:
  timeout_s: 0.003          # no fresh frame from a sensor source for longer -> SAFE (zero torque, next cycle)
  imu_timeout_s: 0.025      # IMU older than this -> zero assistance (tau_d = 0); the controller keeps running
  startup_timeout_s: 0.5    # every source must have answered within this long after start
  recover_s: 0.1            # fresh data this long after a watchdog trip -> RUN again; null = stay latched
  lane_timeout_s: 0.05      # no refined tau_d from the assistance lane for longer -> zero assistance (tau_d = 0)

limits:
  torque_nm: exo            # |u| per joint J1..J5 at the bus: 'exo' = configs/exo.yaml torque_limit_nm, or a list <= it
  # |du/dt| per joint in RUN (a drop to zero is exempt). The SEA motor commands of the passivity law move fast
  # (spring + B theta_r''): in a 5 s virtual run they never needed more than 20 N m/ms, while 4 N m/ms limited
  # 37 % of the J3 cycles. The spring filters motor-torque steps before they reach the wearer.
  rate_nm_s: [4000.0, 4000.0, 20000.0, 20000.0, 20000.0]

safe_mode:
  ak80_kd: 0.0              # SAFE: AK80 MIT command p = v = Kp = tau = 0 with this Kd (0: free, > 0: damped)

controller:                 # passivity controller (atp_warp.control.passivity): gain set and tanks
  config: controller
  set: exo
  tanks: tanks

plausibility:               # a value farther than this from the last accepted one is a spike: frame rejected
  q_step_rad: 0.05          # joint angle per frame (50 rad/s at 1 kHz)
  theta_step_rad: 0.05      # AK80 position per frame
  tau_e_step_nm: 15.0       # torque sensor per frame
  q_h_step_rad: 0.25        # IMU angle per sample (50 rad/s at 200 Hz)

# Joint rates of J3..J5 from the encoder angles: dirty derivative with this cutoff; 0 = backward difference.
# The passivity controller is sensitive to lag in q_dot: on the virtual device cutoffs of 30..100 Hz drove its
# command to 1200..2000 N m, the backward difference kept it at 20 N m (with the encoders below).
encoder_velocity_cutoff_hz: 0
# The wearer's q_h-dot for the torque reference: least-squares slope over the IMU samples of this window [s]
# (0: backward difference; the simulations use configs/pipeline.yaml qd_window_s, 0, with their ideal pose). With
# white IMU pose noise of 1e-3 rad at 200 Hz the backward difference moves tau_h by 2.8-8.7 N m RMS, 0.04 s by 1-3.5
# (bench/qd_estimator.py, docs/benchmarks.md "q̇_h estimator"); its cost is a lag of half the window.
imu_qd_window_s: 0.04

calibration: hw_calibration.yaml   # zero offsets (under configs/, or an absolute path); required to start

estop: {bus: shoulder, id: 0x001}  # any frame with this ID on that bus: e-stop (latched)

ak80:
  bus: arm
  reply_id: 0x000           # manual: replies come on "0x00 + driver ID" with the driver ID in DATA[0]
  motors:                   # theta = sign * p / ratio - zero; motor torque = sign * u / ratio
    J3: {id: 3, ratio: 1.0, sign: 1}
    J4: {id: 4, ratio: 1.0, sign: 1}
    J5: {id: 5, ratio: 1.0, sign: 1}

direct_drive:               # q = sign * position - zero, qd = sign * velocity, command torque = sign * u
  J1:
    bus: shoulder
    sign: 1
    enable:  {id: 0x141, data: [0x88, 0, 0, 0, 0, 0, 0, 0]}
    disable: {id: 0x141, data: [0x80, 0, 0, 0, 0, 0, 0, 0]}
    command:
      id: 0x141
      dlc: 8
      const: {0: 0xA1}
      fields:
        torque_nm: {byte: 4, length: 2, signed: true, endian: little, scale: 0.01, limits: [-80.0, 80.0]}
    reply:
      id: 0x241
      dlc: 8
      fields:
        status:         {byte: 0, length: 1, signed: false, scale: 1, limits: [0, 255]}
        torque_nm:      {byte: 1, length: 2, signed: true, endian: little, scale: 0.01, limits: [-100.0, 100.0]}
        velocity_rad_s: {byte: 3, length: 2, signed: true, endian: little, scale: 0.001, limits: [-30.0, 30.0]}
        position_rad:   {byte: 5, length: 3, signed: true, endian: little, scale: 5.0e-7, limits: [-4.0, 4.0]}
  J2:
    bus: shoulder
    sign: 1
    enable:  {id: 0x142, data: [0x88, 0, 0, 0, 0, 0, 0, 0]}
    disable: {id: 0x142, data: [0x80, 0, 0, 0, 0, 0, 0, 0]}
    command:
      id: 0x142
      dlc: 8
      const: {0: 0xA1}
      fields:
        torque_nm: {byte: 4, length: 2, signed: true, endian: little, scale: 0.01, limits: [-80.0, 80.0]}
    reply:
      id: 0x242
      dlc: 8
      fields:
        status:         {byte: 0, length: 1, signed: false, scale: 1, limits: [0, 255]}
        torque_nm:      {byte: 1, length: 2, signed: true, endian: little, scale: 0.01, limits: [-100.0, 100.0]}
        velocity_rad_s: {byte: 3, length: 2, signed: true, endian: little, scale: 0.001, limits: [-30.0, 30.0]}
        position_rad:   {byte: 5, length: 3, signed: true, endian: little, scale: 5.0e-7, limits: [-4.0, 4.0]}

torque_sensors:             # tau_e (torque of the wearer on the robot), fields named by joint; tau_e = value - zero
  tau_a:
    bus: sensors
    id: 0x301
    dlc: 8
    fields:
      J1: {byte: 0, length: 2, signed: true, endian: little, scale: 0.005, limits: [-150.0, 150.0]}
      J2: {byte: 2, length: 2, signed: true, endian: little, scale: 0.005, limits: [-150.0, 150.0]}
      J3: {byte: 4, length: 2, signed: true, endian: little, scale: 0.005, limits: [-150.0, 150.0]}
      J4: {byte: 6, length: 2, signed: true, endian: little, scale: 0.005, limits: [-150.0, 150.0]}
  tau_b:
    bus: sensors
    id: 0x302
    dlc: 2
    fields:
      J5: {byte: 0, length: 2, signed: true, endian: little, scale: 0.005, limits: [-150.0, 150.0]}

encoders:                   # joint angles J3..J5: q = wrap(sign * angle_rad - zero) to (-pi, pi]
  # J3, J5: 3590S-2-104L 10-turn potentiometers through a 24-bit ADC, 20 bits kept (counts 0..2^20-1 = 10 turns,
  # 6.0e-5 rad). Resolution matters: q_dot is a backward difference, and with a 16-bit ADC (9.6e-4 rad steps,
  # +-0.96 rad/s rate noise) the passivity controller asked for up to 598 N m on the virtual device (20 N m here).
  J3:
    bus: sensors
    sign: 1
    id: 0x311
    dlc: 4
    fields:
      angle_rad: {byte: 0, length: 4, signed: false, endian: little, mask: 0xFFFFF, scale: 5.992112452678286e-05,
                  offset: -31.41592653589793, limits: [-31.42, 31.42]}
  J4:                       # QY2204-SSI absolute, 18-bit single turn (counts 0..262143 = one turn)
    bus: sensors
    sign: 1
    id: 0x312
    dlc: 4
    fields:
      angle_rad: {byte: 0, length: 4, signed: false, endian: big, mask: 0x3FFFF, scale: 2.396844980841822e-5,
                  limits: [0.0, 6.2832]}
  J5:
    bus: sensors
    sign: 1
    id: 0x313
    dlc: 4
    fields:
      angle_rad: {byte: 0, length: 4, signed: false, endian: little, mask: 0xFFFFF, scale: 5.992112452678286e-05,
                  offset: -31.41592653589793, limits: [-31.42, 31.42]}

imu:                        # IMU fusion box: the wearer's 4 MyoArm coordinates q_h (rad) at imu_hz
  bus: shoulder
  id: 0x321
  dlc: 8
  fields:
    elv_angle:     {byte: 0, length: 2, signed: true, endian: little, scale: 1.0e-4, limits: [-3.2, 3.2]}
    shoulder_elv:  {byte: 2, length: 2, signed: true, endian: little, scale: 1.0e-4, limits: [-3.2, 3.2]}
    shoulder_rot:  {byte: 4, length: 2, signed: true, endian: little, scale: 1.0e-4, limits: [-3.2, 3.2]}
    elbow_flexion: {byte: 6, length: 2, signed: true, endian: little, scale: 1.0e-4, limits: [-3.2, 3.2]}

virtual:                    # the virtual device (atp_warp.hw.virtual_device): exo dynamics + a simulated wearer
  motion: synthetic/elbow_flexion   # library clip the wearer follows (q_h, mapped to exo joints by the kinmap)
  # Cuffs + soft tissue between the wearer's arm and the exo (joint space): tau_e = K_c (q_w - q) + D_c (qd_w - qd)
  cuff_stiffness_nm_rad: [600.0, 600.0, 150.0, 150.0, 10.0]
  cuff_damping_nms_rad: [15.0, 15.0, 2.5, 2.5, 0.15]
  model_friction: true      # joint friction of configs/exo.yaml in the plant
  temperature_c: 30         # reported by the AK80 replies
