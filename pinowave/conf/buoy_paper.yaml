# Paper case A (Sec. III.A): PINO from 5 buoy time series, n_F = 3, m = 128, w = 32
# (201,341,209 weights), AdamW lr 1e-3 halved every 25 epochs, batch 8, early stopping after
# 50 epochs without a better validation loss, up to 300 epochs, best weights tested.
#
#   pinowave generate --config conf/data/paper.yaml --out data/paper.h5    # once (CPU-heavy)
#   pinowave fit --config conf/buoy_paper.yaml
#
# Needs a GPU with about 24 GB at batch 8 (the paper used an RTX 3090). The dataset is
# generated from conf/data/paper.yaml if data/paper.h5 is missing. Paper result: test mean
# SSP(eta) = 0.1035, best validation loss after 52 epochs.
seed_everything: 0
trainer:
  max_epochs: 300
  accelerator: auto
  devices: 1
model:
  layers: 3
  modes: 128
  width: 32
  padding: 12
  lr: 0.001
  lr_step_epochs: 25
  lr_gamma: 0.5
data:
  path: data/paper.h5
  generate_config: paper            # a packaged generation config (pinowave/conf/data/paper.yaml), or a YAML path
  case: buoy
  batch_size: 8
  num_workers: 4
early_stopping:
  patience: 50
test_after_fit: true
mlflow:
  experiment_name: paper-buoy
  run_name: case-A
