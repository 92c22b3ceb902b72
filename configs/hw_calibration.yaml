# Zero-pose calibration of the exoskeleton (arm hanging down, q = 0, springs unloaded, no wearer):
# the raw readings at that pose. Written by the calibration procedure; atp_warp.hw refuses to start without
# an entry for every encoder, direct-drive module, AK80 motor and torque-sensor channel of configs/hw.yaml.
# The virtual device mounts its sensors with these same offsets, so the driver's decoding is exercised.
encoders_zero_rad: {J3: 0.0123, J4: 3.0416, J5: -0.0789}    # sign * angle_rad at q = 0
direct_drive_zero_rad: {J1: 0.0, J2: 0.0}                    # sign * position_rad at q = 0
motors_zero_rad: {J3: 0.0, J4: 0.0, J5: 0.0}                 # sign * p / ratio at theta = 0 (after the zero frame)
torque_sensors_zero_nm: {J1: 0.12, J2: -0.08, J3: 0.05, J4: 0.02, J5: 0.0}
