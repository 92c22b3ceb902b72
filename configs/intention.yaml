# Intention predictor (issue 6 item 3): q_m at +10 ... +70 ms from the last window of (q_m, qdot_m).
# Read by atp_warp.control.intention.IntentionConfig. Data: the normal transparent-mode interaction data of
# configs/anomaly.yaml (its `data` block: the same simulator, wearer, sensors and train / held-out clips).

data: anomaly                 # config whose `data` block makes the training and held-out recordings
window: 16                    # samples of (q, qdot) at data.rate_hz (150 ms at 100 Hz)
horizons: [1, 2, 3, 4, 5, 6, 7]   # samples ahead (10 ... 70 ms); the refiner's horizon N_p = 7 at dt = 10 ms
hidden: 64                    # MLP shared by the joints: 2 x window inputs -> len(horizons) residuals
layers: 2
train:
  steps: 4000
  batch: 512
  lr: 2.0e-3
  weight_decay: 1.0e-5
  seed: 0
  stride: 1                   # window ends every `stride` samples (train and held-out)
