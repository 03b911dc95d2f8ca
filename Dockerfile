# The API, the worker and the migration step share this image (docker-compose.yml).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    # numba caches compiled kernels beside the source, which is read-only here.
    NUMBA_CACHE_DIR=/tmp/numba-cache

WORKDIR /app
COPY requirements.lock ./
RUN pip install -r requirements.lock

COPY pyproject.toml alembic.ini ./
COPY services ./services
COPY api ./api
COPY worker ./worker
COPY broker ./broker
COPY cli ./cli
COPY client ./client
COPY devstack ./devstack
COPY migrations ./migrations
RUN pip install --no-deps . \
    && useradd --create-home --uid 10001 c3dsim \
    && mkdir -p /data && chown c3dsim /data

USER c3dsim
EXPOSE 8000
CMD ["uvicorn", "api.main:app", "--host", "0.0.0.0", "--port", "8000"]
