# Production path, with official images. The API and worker services are added
# with issue 3; today the core runs as a library and the `c3dsim` CLI.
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
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20

volumes:
  postgres-data:
  redis-data:
