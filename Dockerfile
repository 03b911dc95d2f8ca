# The API, the worker and the migration step share this image (docker-compose.yml).
# Two stages: uv installs the runtime group of uv.lock (hashes checked, no dev
# tools) into /app/.venv; the final image gets that venv and the code, not uv.

FROM python:3.11-slim AS builder
ENV UV_COMPILE_BYTECODE=1 \
    UV_LINK_MODE=copy \
    UV_PYTHON_DOWNLOADS=never \
    UV_PROJECT_ENVIRONMENT=/app/.venv \
    PIP_DISABLE_PIP_VERSION_CHECK=1
# The same uv as the Makefile's.
RUN pip install --no-cache-dir uv==0.13.15
WORKDIR /app
# The dependencies first, in a layer of their own: a change to the code alone
# does not install them again.
COPY pyproject.toml uv.lock ./
RUN uv sync --frozen --no-dev --no-install-project --no-editable
COPY services ./services
COPY api ./api
COPY worker ./worker
COPY broker ./broker
COPY cli ./cli
COPY client ./client
COPY devstack ./devstack
# The project itself, as a regular install (the `c3dsim` command); the code
# stays importable from /app too, where alembic.ini and migrations/ expect it.
RUN uv sync --frozen --no-dev --no-editable

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/app/.venv/bin:$PATH \
    # numba caches compiled kernels beside the source, which is read-only here.
    NUMBA_CACHE_DIR=/tmp/numba-cache
WORKDIR /app
COPY --from=builder /app/.venv /app/.venv
COPY pyproject.toml alembic.ini ./
COPY services ./services
COPY api ./api
COPY worker ./worker
COPY broker ./broker
COPY cli ./cli
COPY client ./client
COPY devstack ./devstack
COPY migrations ./migrations
RUN useradd --create-home --uid 10001 c3dsim \
    && mkdir -p /data && chown c3dsim /data

USER c3dsim
EXPOSE 8000
CMD ["uvicorn", "api.main:app", "--host", "0.0.0.0", "--port", "8000"]
