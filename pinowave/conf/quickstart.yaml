# pinowave quickstart: generate a small dataset, train a CPU-sized PINO, test it, log it.
#
#   pinowave fit --config conf/quickstart.yaml
#
# One command does it all: data/quickstart.h5 is generated from conf/data/quickstart.yaml if
# it is missing (36 buoy + radar samples, 244 x 244 grid, dx = 7.8 m, dt = 0.4 s), the PINO
# trains for up to 30 epochs on the 22 training samples, the best checkpoint is tested on the
# 7 test samples (test_after_fit), and everything goes to MLflow in ./mlflow.db:
#
#   mlflow ui --backend-store-uri sqlite:///mlflow.db
#
# Then reconstruct a file with the logged model:
#
#   pinowave reconstruct --model runs:/<run id>/model --input data/quickstart.h5 --out fields.h5
#
# Any key can be overridden on the command line, e.g. --trainer.max_epochs 5.
seed_everything: 0
trainer:
  max_epochs: 30
  accelerator: auto
  devices: 1
  log_every_n_steps: 1
model:
  # CPU-sized (the paper's case A is layers 3, modes 128, width 32: 201 M weights). 64 modes
  # of the padded 256 x 256 grid reach 3.9 rad/s and 0.2 rad/m, well above the spectral peaks.
  layers: 2
  modes: 64
  width: 12
  padding: 12          # 244 + 12 = 256 points per axis in the Fourier layers
  lr: 0.003
  lr_step_epochs: 10   # halve the learning rate every 10 epochs (paper: 25 of up to 300)
data:
  path: data/quickstart.h5
  generate_config: quickstart            # a packaged generation config (pinowave/conf/data/quickstart.yaml), or a YAML path
  case: buoy
  batch_size: 2
  num_workers: 0
early_stopping:
  patience: 10
test_after_fit: true
mlflow:
  experiment_name: quickstart
  run_name: quickstart
