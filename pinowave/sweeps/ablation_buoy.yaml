# The ablation of docs/ablation.md at the CPU preset's budget: case A on the paper dataset
# (conf/cpu_buoy.yaml, 28 min of training per trial on 2 CPU cores, then the test), over
# where Phi^s comes from, how the loss terms are weighted and the x taper before the linear
# potential. 12 trials: about 6 h on 2 cores, or 30 min with --workers 12 on 12 machines
# sharing a storage (docs/tuning.md).
#
#   pinowave generate --config conf/data/paper.yaml --out data/paper.h5   # once
#   pinowave sweep --config sweeps/ablation_buoy.yaml
#   pinowave sweep-report sweeps/ablation_buoy.yaml
study_name: ablation_buoy
base_config: ../conf/cpu_buoy.yaml
overrides:
  - --trainer.enable_progress_bar=false
  - --test_after_fit=true            # every variant gets its test SSPs and heat maps
  - --checkpoint.save_last=false
  - --mlflow.experiment_name=ablation-buoy
search_space:
  model.surface_potential: [linear, linear_plus_network, network]
  model.loss_balancing: [fixed, relobralo]
  model.potential_window_alpha: [0.05, 0.5]
sampler: {name: grid}
objective: {metric: val_ssp, direction: minimize}   # the losses of the variants are not comparable
pruning: {enabled: false}
