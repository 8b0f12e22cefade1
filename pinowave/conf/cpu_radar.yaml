# Paper case B on a CPU: the paper dataset (conf/data/paper.yaml: 1056 samples, 634 / 211 /
# 211), 50 radar snapshots in, one calibration buoy (x = 972.7 m) in the sensor loss, the
# radar images themselves in the loss too (model.radar_weight), a CPU-sized PINO trained for
# 28 min (trainer.max_time) on 2 cores: 25 epochs of ~70 s on the development machine
# (docs/radar.md: test SSP(eta) 0.1129, SSP(Phi^s) 0.0968, run 678939e0; without the radar
# term and with 64 x 64 modes 0.1612 / 0.1278; the paper's GPU model: 0.1341).
#
#   pinowave generate --config conf/data/paper.yaml --out data/paper.h5    # once (CPU-heavy: 23-35 min here)
#   pinowave fit --config conf/cpu_radar.yaml
#
# What makes case B learn is input_normalization: standardize (docs/radar.md): the raw
# intensities fall ~10x with range (the nominal incidence angle), and that trend, not the
# waves, dominates the raw input; standardised per range bin with training-set statistics,
# the wave modulation is what the lifting layer sees. What makes it beat the paper is
# radar_weight: the paper's loss sees one buoy; this term compares the tilt modulation of
# the predicted eta with every lit pixel of the snapshots, free of the radar's calibration.
# The time axis of the output is subsampled to dt = 0.4 s (t_stride 2: 500 x 250 points);
# the snapshots (every 2 s) are all kept. x is not subsampled: the calibration buoy (index
# 249) would only stay on strides 3 and 83, and dx = 11.7 m resolves 100 m waves poorly.
# Paper (n_F 3, m 128, w 64, 805 M weights, 300 epochs max, GPU): test mean SSP(eta) = 0.1341.
seed_everything: 0
trainer:
  max_epochs: 40
  max_time: "00:00:28:00"   # the budget: training stops after 28 min (then test); best val checkpoint
  accelerator: cpu
  devices: 1
model:
  layers: 2
  modes: 128           # x wavenumbers of the 512 padded points: up to 0.40 rad/m (6.4 k_p at Lp = 100 m): the short waves carry the radar's tilt modulation
  time_modes: 32       # t frequencies of the 256: up to 1.96 rad/s; same weights as 64 x 64 (test SSP(eta) 0.1129 against 0.1286, docs/radar.md)
  width: 12
  padding: 12
  time_padding: 6      # 250 -> 256 time points in the Fourier layers, a fast FFT length (docs/ablation.md)
  input_normalization: standardize
  potential_window_alpha: 0.5   # taper the outer quarters before the linear Phi^s (docs/loss.md)
  regularization_weight: 1.0    # paper 0.25; its amplitude pull offsets the physics terms' bias towards small waves (docs/radar.md)
  radar_weight: 1.0             # not in the paper (0); 4 and more, or radar noise of 10 % of the intensity range, let the fields shrink to nothing unless model.radar_amplitude_gate is on (docs/radar.md)
  lr: 0.003
  lr_schedule: budget  # linear decay to 0 over the 28 min (docs/training.md)
  refine_steps: 0      # instance-wise refinement at test/predict, off; for case B 40 steps at lr 3e-4 (--model.refine_steps 40 --model.refine_lr 3e-4: test SSP(eta) 0.1145 -> 0.1057, 3.8 s a sample); 160 steps overfit the one buoy (docs/radar.md)
data:
  path: data/paper.h5
  generate_config: paper            # a packaged generation config (pinowave/conf/data/paper.yaml), or a YAML path
  case: radar
  t_stride: 2
  batch_size: 4
  num_workers: 0
early_stopping:
  patience: 10
test_after_fit: true
mlflow:
  experiment_name: cpu-radar
  run_name: case-B-cpu
