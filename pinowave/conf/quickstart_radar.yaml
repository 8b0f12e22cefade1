# Radar case B on the quickstart data: the quickstart's CPU-sized PINO with the settings of
# conf/cpu_radar.yaml (radar input standardised per range bin, the radar images in the loss,
# 128 x-modes with 32 t-modes, variance weight 1, the wider potential taper), trained for
# 100 epochs on the 22 training samples: about 4 min on 2 cores.
#
#   pinowave fit --config conf/quickstart_radar.yaml
#
# docs/radar.md: the validation calibration term falls 12.5x (1.020 -> 0.082 in 100 epochs)
# and the best checkpoint by that term gives test SSP(eta) 0.139, SSP(Phi^s) 0.135, test
# calibration term 0.084. With 30 epochs of the quickstart's step schedule it stalls near
# 0.13 (7.7x): 22 samples want more epochs.
seed_everything: 0
trainer:
  max_epochs: 100
  accelerator: auto
  devices: 1
  log_every_n_steps: 1
model:
  layers: 2
  modes: 128           # of the padded 256 along x: the short waves carry the tilt modulation (docs/radar.md)
  time_modes: 32       # of the 256 along t; same weights as 64 x 64
  width: 12
  padding: 12          # 244 + 12 = 256 points per axis in the Fourier layers
  input_normalization: standardize   # case B needs it: the raw intensities fall ~10x with range (docs/radar.md)
  potential_window_alpha: 0.5        # taper the outer quarters before the linear Phi^s (docs/loss.md)
  regularization_weight: 1.0         # paper 0.25 (docs/radar.md)
  radar_weight: 1.0                  # the radar images in the loss (not in the paper: 0)
  lr: 0.003
  lr_step_epochs: 30   # halve the learning rate every 30 epochs
data:
  path: data/quickstart.h5
  generate_config: quickstart        # generated if missing, as with conf/quickstart.yaml
  case: radar
  batch_size: 2
  num_workers: 0
checkpoint:
  monitor: val/sensor  # the held-out calibration buoy: val/loss flattens at ~40 epochs while
                       # this term keeps falling (test SSP(eta) 0.139 against 0.151, better on 7 of 7)
early_stopping:
  monitor: val/sensor
  patience: 30
test_after_fit: true
mlflow:
  experiment_name: quickstart
  run_name: quickstart-radar
