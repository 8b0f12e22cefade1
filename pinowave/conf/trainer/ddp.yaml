# Distributed data parallel (DDP) training: one process per device, gradients averaged.
# A group config for the Lightning trainer, to add to any training config:
#
#   pinowave fit --config conf/quickstart.yaml --trainer conf/trainer/ddp.yaml
#
# One machine: Lightning starts the processes itself (devices: auto = every GPU).
# Several machines or a cluster: start one process per device with torchrun or SLURM's srun
# and set devices / num_nodes to match (Lightning reads the rank from the launcher's
# environment). See docs/scaleout.md.
#
# batch_size in the data config is per process: the global batch is
# batch_size * devices * num_nodes (the paper's 8 = 4 per GPU on 2 GPUs, for instance).
# Every process reads its own share of the training set (DistributedSampler, no overlap).
# Only rank 0 writes: Lightning's loggers (MLflow) and ModelCheckpoint are rank-zero only;
# metrics logged with sync_dist=True are averaged over the processes first.
accelerator: auto
devices: auto
num_nodes: 1
strategy:
  class_path: lightning.pytorch.strategies.DDPStrategy
  init_args:
    # null: NCCL on GPUs, gloo on CPUs
    process_group_backend: null
    # every parameter of the PINO receives a gradient at every step
    find_unused_parameters: false
    # keep gradient buckets as views of the parameters (less memory on large PINOs)
    gradient_as_bucket_view: true
use_distributed_sampler: true
sync_batchnorm: false
