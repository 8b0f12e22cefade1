# Paper case B (Sec. III.B): PINO from 50 X-band radar snapshots, calibrated by one buoy
# (x = 972.7 m) in the sensor loss only; n_F = 3, m = 128, w = 64 (805,356,957 weights),
# AdamW lr 1e-3 halved every 25 epochs, batch 8, early stopping after 50 epochs, up to 300.
#
#   pinowave generate --config conf/data/paper.yaml --out data/paper.h5    # once (CPU-heavy)
#   pinowave fit --config conf/radar_paper.yaml
#
# Paper result: test mean SSP(eta) = 0.1341, best validation loss after 243 epochs. If one GPU
# is too small at batch 8, add --trainer conf/trainer/ddp.yaml (batch_size is per process).
seed_everything: 0
trainer:
  max_epochs: 300
  accelerator: auto
  devices: 1
model:
  layers: 3
  modes: 128
  width: 64
  padding: 12
  lr: 0.001
  lr_step_epochs: 25
  lr_gamma: 0.5
data:
  path: data/paper.h5
  generate_config: paper            # a packaged generation config (pinowave/conf/data/paper.yaml), or a YAML path
  case: radar
  batch_size: 8
  num_workers: 4
early_stopping:
  patience: 50
test_after_fit: true
mlflow:
  experiment_name: paper-radar
  run_name: case-B
