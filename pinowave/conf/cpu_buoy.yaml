# Paper case A on a CPU: the paper dataset (conf/data/paper.yaml: 1056 samples, 634 / 211 /
# 211), a CPU-sized PINO, 28 minutes of training on 2 cores (trainer.max_time).
#
#   pinowave generate --config conf/data/paper.yaml --out data/paper.h5    # once (CPU-heavy)
#   pinowave fit --config conf/cpu_buoy.yaml
#
# The time axis is subsampled to dt = 0.8 s (t_stride 4: 500 x 125 points). Its Nyquist
# frequency, 3.9 rad/s, is 5 times the highest peak frequency (0.79 rad/s at Lp = 100 m) and
# twice the highest t-mode the model keeps, and a step costs 0.6x that of dt = 0.4 s, so the
# 28 min hold 1.7x the epochs (docs/ablation.md, "A coarser time step"). The epochs bought go
# to three more Fourier layers (docs/ablation.md, "Depth", and the fifth layer after it). The
# trained model reconstructs on the paper's own 0.2 s grid as accurately (pinowave reconstruct
# --t_stride 1). The x axis cannot be subsampled: the paper's buoys (indices 125, 187, 249,
# 311, 374) would leave the grid (docs/training.md).
# Size it for another machine with benchmarks/training_step.py --nx 500 --nt 125.
# Paper (n_F 3, m 128, w 32, 300 epochs max, GPU): test mean SSP(eta) = 0.1035.
seed_everything: 0
trainer:
  max_epochs: 100           # not reached on 2 cores (17-28 epochs): the time below is the budget
  max_time: "00:00:28:00"   # the budget: training stops after 28 min (then test); best val checkpoint
  accelerator: cpu
  devices: 1
model:
  layers: 5            # 12.9 M weights with the modes below (11.8 M with 128 / 128 / 32: test SSP(eta) 0.1063 in 24 epochs of the 28 min against 0.1099 with 4 layers in 26 (paired -0.0037, better on 210 of 211), 0.1133 with 3 and 0.1286 with 2 (docs/ablation.md, "Depth" and "Two seeds ..., and a fifth layer"))
  modes: 192           # x wavenumbers of the 512 padded points for the waves travelling towards +x (the seas' direction): up to 0.60 rad/m
  counter_modes: 32    # those towards -x, which hold 0.9 % of the energy; 192 / 32 / 40 against the paper-like 128 / 128 / 32: test SSP(eta) 0.1008 against 0.1049 in 28 epochs each, better on 210 of 211; 0.1025 in the 24 epochs of a 28-min run, still better on 183 of 211 (docs/ablation.md, "Fourier modes in the direction of travel")
  time_modes: 40       # t frequencies of the 128 padded points: up to 2.45 rad/s, the frequency of 0.6 rad/m waves
  width: 12
  padding: 12          # 500 -> 512 points along x in the Fourier layers
  time_padding: 3      # 125 -> 128 along t, a fast FFT length; the padded record is 102.4 s as with 250 + 6 at dt = 0.4 s
  lr: 0.005            # peak of the budget schedule: test SSP(eta) 0.1350 against 0.1359 at 0.003, paired -0.0019 on 166 of 180 samples (docs/ablation.md)
  lr_schedule: budget  # linear decay to 0 over the 28 min (docs/ablation.md: test SSP(eta) 0.1471 against 0.1533, better on 211 of 211 samples)
  refine_steps: 0      # instance-wise refinement at test/predict, off: 160 steps (--model.refine_steps 160) take about 19 s a sample on 2 cores (docs/training.md, "Instance-wise refinement")
data:
  path: data/paper.h5
  generate_config: paper            # a packaged generation config (pinowave/conf/data/paper.yaml), or a YAML path
  case: buoy
  t_stride: 4
  batch_size: 4
  num_workers: 0
early_stopping:
  patience: 10
test_after_fit: true
mlflow:
  experiment_name: cpu-buoy
  run_name: case-A-cpu
