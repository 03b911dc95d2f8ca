"""Running c3dsim locally: real PostgreSQL and Redis from PyPI wheels, then the API and a worker."""
