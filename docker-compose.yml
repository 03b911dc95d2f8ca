# Production path, with official images. It cannot run on the development
# machines (no Docker engine); tests/test_compose.py keeps it consistent with
# the code. `docker compose up --build` serves on http://localhost:8000.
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
    C3DSIM_TASK_TIME_LIMIT_S: "300"
    C3DSIM_VISIBILITY_TIMEOUT_S: "3600"
  volumes:
    # Originals and parsed arrays: the API writes them, the workers read them.
    - blobs:/data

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
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 10

  worker:
    <<: *c3dsim
    command: ["celery", "-A", "worker.app:celery_app", "worker", "--queues", "interactive", "--concurrency", "2", "--pool", "prefork", "--loglevel", "INFO", "--without-gossip", "--without-mingle"]
    depends_on:
      migrate:
        condition: service_completed_successfully
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "celery", "-A", "worker.app:celery_app", "inspect", "ping", "--timeout", "5"]
      interval: 30s
      timeout: 15s
      retries: 5

volumes:
  postgres-data:
  redis-data:
  blobs:
