# A small dataset to try pinowave end to end on a laptop CPU in minutes:
# 3 peak wavelengths x 3 steepnesses x 4 samples = 36 samples (22 / 7 / 7),
# a coarser grid (dx = 7.8 m, dt = 0.4 s) saved on 244 x 244 points (1906 m x 97.6 s),
# which the PINO pads by 12 to 256 x 256.
#   pinowave generate --config quickstart --out data/quickstart.h5
grid:
  domain_length: 2000.0
  n_points: 256
  saved_points: 244
  dt_out: 0.4
  n_steps_out: 244
  future_horizon: 40.0    # s of forecast truth after the record (100 steps)
depth: 500.0
sea_states:
  peak_wavelengths: [120.0, 160.0, 200.0]   # >= 15 points per wavelength
  steepnesses: [0.03, 0.06, 0.09]
  samples_per_combination: 4
  base_seed: 0
physics:
  order: 4
  truncation: consistent
  relaxation_periods: 20.0
  ramp_periods: 5.0
  max_wavenumber_factor: null   # all modes; a diverging steep sample gets the stabilisation filter
  dt: 0.2                 # coarser than the default (omega_max dt = 0.4 instead of 0.31): quick, SSP error ~1e-3
sensors:
  n_buoys: 5
  radar:
    antenna_height: 30.0
    interval: 2.0         # 49 snapshots
split: {train: 0.6, val: 0.2, test: 0.2, seed: 0}
batch_size: 12
dtype: float64
device: cpu
