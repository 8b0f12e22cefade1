# The hyperparameter study of paper Appendix A, case A (buoys -> eta), Table A1:
# layers {2, 3, 4} x modes {64, 128, 256} x width {16, 32, 48, 64}, 36 grid points, each
# trained like the selected model (conf/buoy_paper.yaml: AdamW, lr 1e-3 halved every 25
# epochs, batch 8, early stopping after 50 epochs, at most 300), ranked by the best
# validation loss. Several rows did not fit the authors' 24 GB GPU; they end as FAIL
# (out_of_memory) here too on a small GPU.
#
#   pinowave sweep --config sweeps/buoy_paper.yaml                 # resume: the same command
#   pinowave sweep --config sweeps/buoy_paper.yaml --workers 4     # 4 processes (one GPU each)
#   pinowave sweep-report sweeps/buoy_paper.yaml                   # Table A1, ours vs paper
study_name: buoy_paper
base_config: ../conf/buoy_paper.yaml
overrides:
  - --test_after_fit=false           # trials are ranked on the validation set; test the winner
  - --checkpoint.save_last=false     # an interrupted trial restarts; keep only the best weights
search_space:
  model.layers: [2, 3, 4]
  model.modes: [64, 128, 256]
  model.width: [16, 32, 48, 64]
sampler: {name: grid}
objective: {metric: val_loss, direction: minimize}
pruning: {enabled: false}   # the paper trained every configuration to its early stop
paper_case: A
