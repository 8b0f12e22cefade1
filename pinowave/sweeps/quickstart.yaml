# A small study to try `pinowave sweep` end to end on a CPU in a few minutes: a 2 x 2 grid of
# tiny PINOs (Fourier layers {1, 2} x width {8, 16}, 16 modes) trained for 3 epochs each on the
# quickstart dataset of conf/quickstart.yaml.
#
#   pinowave generate --config quickstart --out data/quickstart.h5   # first (see docs/tuning.md)
#   pinowave sweep --config sweeps/quickstart.yaml                   # or --workers 2
#   pinowave sweep-report sweeps/quickstart.yaml
#   optuna-dashboard optuna-journal.log
study_name: quickstart
base_config: ../conf/quickstart.yaml
overrides:
  - --trainer.max_epochs=3
  - --trainer.enable_progress_bar=false
  - --test_after_fit=false           # trials are ranked on the validation set
  - --checkpoint.save_last=false     # an interrupted trial restarts; keep only the best weights
search_space:
  model.layers: [1, 2]
  model.width: [8, 16]
sampler: {name: grid}
objective: {metric: val_loss, direction: minimize}
pruning: {enabled: false}
