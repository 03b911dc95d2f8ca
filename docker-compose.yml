# Production path, with official images. It cannot run on the development
# machines (no Docker engine); tests/test_compose.py keeps it consistent with
# the code. `docker compose up --build` serves on http://localhost:8000.
#
# Originals and parsed arrays live in MinIO (S3), not on a shared volume: a
# worker on another host needs only DATABASE_URL, REDIS_URL and the S3
# settings below. C3DSIM_DATA_DIR is scratch (upload temp files), in the
# container. Change the MinIO credentials before exposing anything.
x-minio-credentials: &minio-credentials
  MINIO_ROOT_USER: &minio-user c3dsim
  MINIO_ROOT_PASSWORD: &minio-password c3dsim-minio-secret

x-c3dsim: &c3dsim
  build: .
  image: c3dsim:latest
  environment: &c3dsim-env
    DATABASE_URL: postgresql://c3dsim:c3dsim@postgres:5432/c3dsim
    REDIS_URL: redis://redis:6379/0
    C3DSIM_DATA_DIR: /data
    C3DSIM_PUBLIC_URL: http://localhost:8000
    C3DSIM_UPLOAD_LIMIT_BYTES: "268435456"
    C3DSIM_WORKER_CONCURRENCY: "2"
    # Drain tasks running interactive comparisons at once (broker.drain): the
    # worker's --concurrency below, or the sum over workers when you add some.
    C3DSIM_DRAIN_SLOTS: "2"
    C3DSIM_TASK_TIME_LIMIT_S: "300"
    C3DSIM_VISIBILITY_TIMEOUT_S: "3600"
    # A comparison run's own commits do not wait for PostgreSQL's WAL flush (a
    # crash of PostgreSQL may lose the last fraction of a second of them; the
    # sweeper reruns those). "false": every commit waits, as all others do.
    C3DSIM_RUN_ASYNCHRONOUS_COMMIT: "true"
    C3DSIM_BLOB_BACKEND: s3
    C3DSIM_S3_BUCKET: c3dsim
    C3DSIM_S3_ENDPOINT_URL: http://minio:9000
    C3DSIM_S3_REGION: us-east-1
    C3DSIM_S3_PREFIX: blobs
    # boto3 reads these itself; MinIO's root user here, a scoped user in production.
    AWS_ACCESS_KEY_ID: *minio-user
    AWS_SECRET_ACCESS_KEY: *minio-password

services:
  postgres:
    image: postgres:18
    environment:
      POSTGRES_USER: c3dsim
      POSTGRES_PASSWORD: c3dsim
      POSTGRES_DB: c3dsim
    volumes:
      - postgres-data:/var/lib/postgresql
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U c3dsim -d c3dsim"]
      interval: 5s
      timeout: 3s
      retries: 20

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20

  # Official images, pinned (MinIO stopped publishing new community server
  # images in late 2025); any S3-compatible store will do.
  minio:
    image: minio/minio:RELEASE.2025-09-07T16-13-09Z
    command: ["server", "/data", "--console-address", ":9001"]
    environment: *minio-credentials
    volumes:
      - minio-data:/data
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      timeout: 3s
      retries: 20

  # One shot: the bucket the API and the workers use (no error if it exists).
  createbucket:
    image: minio/mc:RELEASE.2025-08-13T08-35-41Z
    command: ["mb", "--ignore-existing", "minio/c3dsim"]
    environment:
      # mc reads an alias from MC_HOST_<alias>: scheme://user:password@host:port
      # (the credentials above; YAML cannot join strings).
      MC_HOST_minio: http://c3dsim:c3dsim-minio-secret@minio:9000
    restart: "no"
    depends_on:
      minio:
        condition: service_healthy

  migrate:
    <<: *c3dsim
    command: ["alembic", "upgrade", "head"]
    restart: "no"
    depends_on:
      postgres:
        condition: service_healthy

  api:
    <<: *c3dsim
    command: ["uvicorn", "api.main:app", "--host", "0.0.0.0", "--port", "8000", "--no-access-log"]
    ports:
      - "8000:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully
      redis:
        condition: service_healthy
      createbucket:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 10

  worker:
    <<: *c3dsim
    command: ["celery", "-A", "worker.app:celery_app", "worker", "--queues", "interactive,batch", "--concurrency", "2", "--pool", "prefork", "--loglevel", "INFO", "--without-gossip", "--without-mingle"]
    depends_on:
      migrate:
        condition: service_completed_successfully
      redis:
        condition: service_healthy
      createbucket:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "celery", "-A", "worker.app:celery_app", "inspect", "ping", "--timeout", "5"]
      interval: 30s
      timeout: 15s
      retries: 5

volumes:
  postgres-data:
  redis-data:
  minio-data:
