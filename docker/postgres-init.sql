-- Run once by the postgres image on an empty volume (docker-entrypoint-initdb.d).
-- POSTGRES_DB creates the MLflow database; the Optuna studies get their own.
CREATE DATABASE optuna OWNER pinowave;
