# GPU override for docker/compose.yaml (needs the NVIDIA driver and NVIDIA Container Toolkit):
#
#   TORCH_VARIANT=cu130 docker compose -f docker/compose.yaml -f docker/compose.gpu.yaml \
#       up -d --build --scale worker=4            # one GPU per worker
#   TORCH_VARIANT=cu130 docker compose -f docker/compose.yaml -f docker/compose.gpu.yaml \
#       --profile fit run --rm trainer            # DDP over all GPUs of the machine
#
# TORCH_VARIANT selects the PyTorch CUDA wheel (cu126, cu128, cu130, ...) and the image tag.

services:
  worker:
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  trainer:
    # DDP: Lightning starts one process per GPU inside the container (conf/trainer/ddp.yaml);
    # NCCL needs a large shared-memory segment.
    command: ["fit", "--config", "conf/quickstart.yaml", "--trainer", "conf/trainer/ddp.yaml", "--test_after_fit=true"]
    shm_size: 16gb
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: all
              capabilities: [gpu]
