# Paper case A on a CPU: the paper dataset (conf/data/paper.yaml: 1056 samples, 634 / 211 /
# 211), a CPU-sized PINO, 28 minutes of training on 2 cores (trainer.max_time).
#
#   pinowave generate --config conf/data/paper.yaml --out data/paper.h5    # once (CPU-heavy)
#   pinowave fit --config conf/cpu_buoy.yaml
#
# The time axis is subsampled to dt = 0.4 s (t_stride 2: 500 x 250 points; the Nyquist
# frequency is still 3.2 times the highest peak frequency). The x axis cannot be subsampled:
# the paper's buoys (indices 125, 187, 249, 311, 374) would leave the grid (docs/training.md).
# Size it for another machine with benchmarks/training_step.py --nx 500 --nt 250.
# Paper (n_F 3, m 128, w 32, 300 epochs max, GPU): test mean SSP(eta) = 0.1035.
seed_everything: 0
trainer:
  max_epochs: 40
  max_time: "00:00:28:00"   # the budget: training stops after 28 min (then test); best val checkpoint
  accelerator: cpu
  devices: 1
model:
  layers: 2
  modes: 128           # x wavenumbers of the 512 padded points: up to 0.40 rad/m (6.4 k_p at Lp = 100 m)
  time_modes: 32       # t frequencies of the 256: up to 1.96 rad/s, the frequency of 0.39 rad/m waves; same weights as 64 x 64, test SSP(eta) 0.1419 against 0.1474 (docs/ablation.md)
  width: 12
  padding: 12          # 500 -> 512 points along x in the Fourier layers
  time_padding: 6      # 250 -> 256 along t, a fast FFT length (262 = 2 x 131 is not): steps 0.82x
  lr: 0.005            # peak of the budget schedule: test SSP(eta) 0.1350 against 0.1359 at 0.003, paired -0.0019 on 166 of 180 samples (docs/ablation.md)
  lr_schedule: budget  # linear decay to 0 over the 28 min (docs/ablation.md: test SSP(eta) 0.1471 against 0.1533, better on 211 of 211 samples)
data:
  path: data/paper.h5
  generate_config: paper            # a packaged generation config (pinowave/conf/data/paper.yaml), or a YAML path
  case: buoy
  t_stride: 2
  batch_size: 4
  num_workers: 0
early_stopping:
  patience: 10
test_after_fit: true
mlflow:
  experiment_name: cpu-buoy
  run_name: case-A-cpu
