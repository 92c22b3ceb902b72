"""hw/: one ATP instance against the CAN-connected exoskeleton, and a virtual exoskeleton to test it.

Modules (each docstring has the details):

* :mod:`.ak80`           CubeMars AK80-64 MIT-mode frames (J3..J5), from the manual, byte-6 slip handled
* :mod:`.yaml_codec`     frames described in ``configs/hw.yaml``: direct-drive modules, torque sensors, joint
                         encoders, IMU box — the place to put the vendors' protocols
* :mod:`.hwconfig`       ``configs/hw.yaml`` + ``configs/hw_calibration.yaml`` → :class:`~.hwconfig.HwConfig`
* :mod:`.interface`      received frames → calibrated :class:`~.interface.SensorState`; rejections counted
* :mod:`.safety`         start-up checks, watchdog/mode machine, :class:`~.safety.SafetyLayer` (the only
                         path to the bus: torque and rate limits, safe mode, e-stop)
* :mod:`.stack`          the single-instance ATP stack: fast lane (M, C, g + passivity controller, 1 kHz) and
                         assistance lane (:class:`~atp_warp.control.pipeline.ATPPipeline`: torque reference at
                         the IMU rate, intention predictor, anomaly score, refiner at 100 Hz), inline or in its
                         own process; ``docs/hw.md``
* :mod:`.driver`         python-can buses and the read → update → write cycle on an absolute 1 kHz grid;
                         :class:`~.driver.LoopStats` (jitter, overruns)
* :mod:`.virtual_device` exo dynamics + simulated wearer behind virtual CAN buses, same frames
* :mod:`.faults`         fault injection on the device's outgoing frames
* :mod:`.rig`            lockstep test rig with a wire monitor
* :mod:`.run`            ``python -m atp_warp.hw.run --virtual --seconds 5 --out DIR``

Data flow of one cycle::

    CAN frames ─read()→ FrameRouter → SensorState (q, q̇, θ, θ̇, τ_e, q_h, per-source receive times)
        update(): SafetyLayer.supervise (watchdog, motor errors, e-stop → INIT/RUN/SAFE/ESTOP)
                  fresh IMU sample → assistance lane (non-blocking) → newest refined τ_d (ramped, robot side)
                  RUN: FastController.step(state, τ_d) → u
    write(): SafetyLayer.write(u): limit (torque, rate, finite) → encode → decode-check → send
"""
