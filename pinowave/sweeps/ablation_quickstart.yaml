# Screening of the loss variants of docs/ablation.md on the quickstart dataset (22 training,
# 7 test samples, 244 x 244): every combination of where Phi^s comes from, how the loss terms
# are weighted and the x taper before the linear potential, each trained like
# conf/quickstart.yaml (30 epochs) and tested, ranked by validation SSP(eta). About 2 min per
# trial on 2 CPU cores. The best variants are then confirmed on the CPU preset (see
# sweeps/ablation_buoy.yaml, docs/ablation.md).
#
#   pinowave sweep --config sweeps/ablation_quickstart.yaml
#   pinowave sweep-report sweeps/ablation_quickstart.yaml
study_name: ablation_quickstart
base_config: ../conf/quickstart.yaml
overrides:
  - --trainer.enable_progress_bar=false
  - --test_after_fit=true            # every variant gets its test SSPs and heat maps
  - --checkpoint.save_last=false
  - --mlflow.experiment_name=ablation-quickstart
search_space:
  model.surface_potential: [linear, linear_plus_network, network]
  model.loss_balancing: [fixed, relobralo]
  model.potential_window_alpha: [0.05, 0.5]
sampler: {name: grid}
objective: {metric: val_ssp, direction: minimize}   # the losses of the variants are not comparable
pruning: {enabled: false}
