# syntax=docker/dockerfile:1.7
#
# pinowave images, built from the repository root (the context must be the repo root):
#
#   CPU trainer/worker (default target):
#     docker build -f docker/Dockerfile -t pinowave:0.1.0-cpu .
#   CUDA trainer/worker: the same image with torch's CUDA wheel (it bundles the CUDA runtime;
#   the host needs only the NVIDIA driver and the NVIDIA Container Toolkit):
#     docker build -f docker/Dockerfile --build-arg TORCH_VARIANT=cu130 -t pinowave:0.1.0-cu130 .
#   Services (MLflow tracking server, optuna-dashboard), no torch:
#     docker build -f docker/Dockerfile --target services -t pinowave-services:0.1.0 .
#
# Every Python package is pinned by docker/constraints.txt (the versions the test suite passes
# with); the base image is pinned by tag. docker/Dockerfile.dockerignore keeps the virtualenv,
# data and run outputs out of the context.

ARG PYTHON_IMAGE=python:3.11.7-slim-bookworm

# --------------------------------------------------------------------------- base
FROM ${PYTHON_IMAGE} AS base
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_CONSTRAINT=/opt/pinowave-constraints.txt \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1
COPY docker/constraints.txt /opt/pinowave-constraints.txt
RUN python -m pip install "pip==26.3" \
 && groupadd --gid 1000 pinowave \
 && useradd --uid 1000 --gid 1000 --create-home --shell /bin/bash pinowave \
 && mkdir -p /mlartifacts /workspace/data \
 && chown pinowave:pinowave /mlartifacts /workspace /workspace/data

# --------------------------------------------------------------------------- services
# MLflow tracking server and optuna-dashboard, with the same MLflow and Optuna versions as the
# workers (the database schemas must match) and psycopg for postgresql:// URLs.
FROM base AS services
RUN python -m pip install mlflow "psycopg[binary]" optuna optuna-dashboard \
 && mlflow --version && optuna-dashboard --version
USER pinowave
WORKDIR /home/pinowave
EXPOSE 5000 8080
CMD ["mlflow", "server", "--help"]

# --------------------------------------------------------------------------- pinowave
FROM base AS pinowave
# cpu, or a CUDA build of the PyTorch index such as cu126, cu128, cu130. The PyTorch index is
# an extra index so that torch's own dependencies come from PyPI at the pinned versions; its
# local version (2.13.0+cpu, 2.13.0+cu130) sorts above PyPI's 2.13.0, so pip takes it.
ARG TORCH_VARIANT=cpu
ARG TORCH_VERSION=2.13.0
RUN python -m pip install --extra-index-url "https://download.pytorch.org/whl/${TORCH_VARIANT}" \
        "torch==${TORCH_VERSION}" \
 && python -c "import torch; assert '${TORCH_VARIANT}' in torch.__version__, torch.__version__"
COPY . /opt/pinowave
RUN python -m pip install "/opt/pinowave" "psycopg[binary]" \
 && python -c "import torch, pinowave; print('torch', torch.__version__, 'pinowave', pinowave.__version__)" \
 && pinowave --help
# Runs start in /workspace (writable by the pinowave user), where conf/ and sweeps/ point at
# the repository copy, so "pinowave fit --config conf/quickstart.yaml" works as in a checkout;
# datasets go to /workspace/data (a volume in docker/compose.yaml).
RUN ln -s /opt/pinowave/conf /workspace/conf && ln -s /opt/pinowave/sweeps /workspace/sweeps
WORKDIR /workspace
USER pinowave
ENTRYPOINT ["pinowave"]
CMD ["--help"]
