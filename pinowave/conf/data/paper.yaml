# The paper's dataset (Ehlers et al., PINO wave reconstruction, Sec. II.C.1; FACTS.md):
# 11 peak wavelengths x 12 steepnesses x 8 random-phase samples = 1056 samples,
# 500 x 500 saved points (1953 m x 100 s), 5 buoys, radar snapshots every 2 s.
#   pinowave generate --config conf/data/paper.yaml --out data/paper.h5
grid:
  domain_length: 2000.0   # m, periodic HOSM domain (2000 m / 512 = 3.906 m, the paper's dx)
  n_points: 512
  saved_points: 500       # first 500 points saved: 1953 m, not periodic (like real data)
  dt_out: 0.2             # s
  n_steps_out: 500        # 100 s record
  future_horizon: 100.0   # s simulated and saved after the record (eta_future, phis_future): forecast truth
depth: 500.0              # m (authors' code; effectively deep for 100-200 m waves)
spectrum:
  gamma: 3.3
  sigma_a: 0.07
  sigma_b: 0.09
sea_states:
  peak_wavelengths: {start: 100.0, stop: 200.0, step: 10.0}   # m
  steepnesses: {start: 0.02, stop: 0.13, step: 0.01}          # epsilon = k_p Hs / 2
  samples_per_combination: 8
  base_seed: 0
physics:
  order: 4
  truncation: consistent  # West et al. (1987), as HOS-ocean
  relaxation_periods: 20.0
  ramp_periods: 5.0       # Dommermuth ramp time constant T_a in Tp (our choice: "a few Tp")
  dt: 0.2                 # s, HOSM step of the seas up to eps = 0.09: SSP <= 3.2e-3 against 0.1 s on every untouched sample (docs/physics.md, "The generator's time step")
  steep_dt: 0.1           # s, the step of the steeper seas, where 0.2 s gives up to 1e-2 on a nearly breaking sample
  steep_from: 0.10        # eps from which a sea takes steep_dt
  steep_order: 6          # HOSM order of the seas from steep_order_from: at M = 4 they are 0.5-10 % (SSP) off the converged series and drift in energy by up to 1e-2 (docs/physics.md, "The HOSM order")
  steep_order_from: 0.07  # M = 4 keeps SSP <= 3.6e-3 against the converged series up to eps = 0.06, 3-8e-3 at 0.07, 0.5-1.4e-2 at 0.08
  max_wavenumber_factor: null  # all modes: a low-pass changes the energetic waves' dynamics (docs/physics.md)
  stabilization:          # only for a sample that diverges with all modes, or whose energy drifts by more than 1e-3 (docs/physics.md, "Steep seas")
    enabled: true
    filter_strength: 36.0 # Hou & Li (2007): exp(-36 (k / k_n)^36) after every step
    filter_order: 36.0
    levels: 3             # k_1 = grid's largest wavenumber, k_(n+1) = cutoff_ratio k_n
    cutoff_ratio: 0.7
sensors:
  n_buoys: 5              # indices 125, 187, 249, 311, 374 (x = 488.3 ... 1460.9 m)
  buoy_positions: null
  radar:
    enabled: true
    antenna_height: 30.0  # m, not given in the paper (20-45 m typical); our choice
    c1: 1.0               # calibration constants, not given in the paper
    c2: 0.0
    interval: 2.0         # s, rotation period: 50 snapshots per 100 s
    noise_std: 0.0
split:
  train: 0.6              # 634 / 211 / 211, stratified by (Lp, epsilon)
  val: 0.2
  test: 0.2
  seed: 0
batch_size: 64            # samples of one Lp, step and order per batch: per Lp, eps 0.02-0.06 (40) at 0.2 s and M = 4, 0.07-0.09 (24) at 0.2 s and M = 6, 0.10-0.13 (32) at 0.1 s and M = 6; a batch's stabilised samples are re-run together (docs/physics.md, "Performance")
dtype: float32           # all-mode float32 agrees with float64 to SSP 3e-4..1.1e-3 at eps 0.13 (docs/physics.md) at half the cost
device: cpu
