"""Studies that repeat the paper's human experiments in simulation.

* :mod:`.emg` — the EMG study (paper fig:EMG): muscle activation of MyoArm-24 under no exoskeleton, gravity
  compensation, open-loop assistance and ATP, on the paper's five tasks (``python -m atp_warp.studies.emg``).
  Pieces: :mod:`.emg_tasks` (the task motions), :mod:`.emg_proxy` (activation → EMG proxy, statistics),
  :mod:`.wearer` (the simulated wearer, the exo-torque → joint-force map, the four conditions).
"""
