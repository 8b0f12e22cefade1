# pinowave on real services: PostgreSQL, an MLflow tracking server, optuna-dashboard, and
# sweep workers (and, on demand, a single trainer). See docs/scaleout.md.
#
#   docker compose -f docker/compose.yaml up -d --build --scale worker=4   # a 4-worker sweep
#   docker compose -f docker/compose.yaml --profile fit run --rm trainer   # one fit + test
#   docker compose -f docker/compose.yaml down            # keeps the volumes; add -v to drop them
#
# MLflow UI: http://localhost:5000   optuna-dashboard: http://localhost:8080
# Ports are published on the loopback interface only. The database password defaults to
# "pinowave"; set POSTGRES_PASSWORD in the environment (or an .env file) before the first up.
#
# GPUs: add docker/compose.gpu.yaml (-f docker/compose.yaml -f docker/compose.gpu.yaml).

name: pinowave

x-pinowave-image: &pinowave-image
  image: pinowave:0.1.0-${TORCH_VARIANT:-cpu}
  build:
    context: ..
    dockerfile: docker/Dockerfile
    target: pinowave
    args:
      TORCH_VARIANT: ${TORCH_VARIANT:-cpu}

x-services-image: &services-image
  image: pinowave-services:0.1.0
  build:
    context: ..
    dockerfile: docker/Dockerfile
    target: services

x-tracking-env: &tracking-env
  MLFLOW_TRACKING_URI: http://mlflow:5000
  # a tracking server that is briefly away is retried (exponential backoff) before a run fails
  MLFLOW_HTTP_REQUEST_MAX_RETRIES: "7"
  MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR: "2"

services:
  postgres:
    image: postgres:15.18-bookworm
    environment:
      POSTGRES_USER: pinowave
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-pinowave}
      POSTGRES_DB: mlflow
    volumes:
      - pgdata:/var/lib/postgresql/data
      - ./postgres-init.sql:/docker-entrypoint-initdb.d/10-databases.sql:ro
    healthcheck:
      test: ["CMD", "pg_isready", "--username=pinowave", "--dbname=optuna"]
      interval: 5s
      timeout: 5s
      retries: 12
      start_period: 10s
    # for workers outside the stack (pinowave sweep --storage postgresql://...@localhost:5432/optuna)
    ports:
      - 127.0.0.1:${POSTGRES_PORT:-5432}:5432
    restart: unless-stopped

  mlflow:
    <<: *services-image
    command:
      - mlflow
      - server
      - --backend-store-uri
      - postgresql://pinowave:${POSTGRES_PASSWORD:-pinowave}@postgres:5432/mlflow
      - --serve-artifacts
      - --artifacts-destination
      - /mlartifacts
      - --host
      - 0.0.0.0
      - --port
      - "5000"
      - --workers
      - "2"
      # Host headers accepted: the compose service name (the workers) and the published port
      # on this machine (the browser); the default would refuse "mlflow:5000".
      - --allowed-hosts
      - mlflow,mlflow:5000,localhost,localhost:5000,127.0.0.1,127.0.0.1:5000
    environment:
      # the GenAI job runner is not used by pinowave
      MLFLOW_SERVER_ENABLE_JOB_EXECUTION: "false"
    volumes:
      - mlartifacts:/mlartifacts
    ports:
      - 127.0.0.1:5000:5000
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:5000/health', timeout=5)"]
      interval: 10s
      timeout: 10s
      retries: 12
      start_period: 30s
    restart: unless-stopped

  optuna-dashboard:
    <<: *services-image
    command:
      - optuna-dashboard
      - postgresql://pinowave:${POSTGRES_PASSWORD:-pinowave}@postgres:5432/optuna
      - --host
      - 0.0.0.0
      - --port
      - "8080"
    ports:
      - 127.0.0.1:8080:8080
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8080/api/meta', timeout=5)"]
      interval: 10s
      timeout: 10s
      retries: 12
      start_period: 20s
    restart: unless-stopped

  # One-shot (no health check: the others wait for it to complete): writes the quickstart
  # dataset into the data volume.
  generate:
    <<: *pinowave-image
    # generate refuses to overwrite a finished file: a second "up" keeps the existing one
    entrypoint: ["/bin/sh", "-ec"]
    command:
      - test -f data/quickstart.h5 || pinowave generate --config conf/data/quickstart.yaml --out data/quickstart.h5
    volumes:
      - data:/workspace/data
    restart: "no"

  # Sweep workers: every replica joins the same Optuna study on PostgreSQL and logs its trials
  # to the MLflow server. Scale with --scale worker=N (no container name, no published port).
  worker:
    <<: *pinowave-image
    command:
      - sweep
      - --config
      - sweeps/quickstart.yaml
      - --storage
      - postgresql://pinowave:${POSTGRES_PASSWORD:-pinowave}@postgres:5432/optuna
      - --workers
      - "1"
    environment:
      <<: *tracking-env
    volumes:
      - data:/workspace/data:ro
    shm_size: 1gb
    depends_on:
      postgres:
        condition: service_healthy
      mlflow:
        condition: service_healthy
      generate:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://mlflow:5000/health', timeout=5)"]
      interval: 30s
      timeout: 10s
      retries: 3
    restart: on-failure:3

  # A single training run (fit, then test of the best checkpoint in the same MLflow run):
  #   docker compose -f docker/compose.yaml --profile fit run --rm trainer
  trainer:
    <<: *pinowave-image
    profiles: ["fit"]
    command: ["fit", "--config", "conf/quickstart.yaml", "--test_after_fit=true"]
    environment:
      <<: *tracking-env
    volumes:
      - data:/workspace/data:ro
      - checkpoints:/workspace/checkpoints
    shm_size: 2gb
    depends_on:
      mlflow:
        condition: service_healthy
      generate:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://mlflow:5000/health', timeout=5)"]
      interval: 30s
      timeout: 10s
      retries: 3
    restart: "no"

volumes:
  pgdata:
  mlartifacts:
  data:
  checkpoints:
