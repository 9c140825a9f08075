# bench-server in a container: slim Python 3.11, the pinned runtime, a non-root user.
# Build from the repository root:  docker build -f docker/Dockerfile -t bench-server .
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/bench-server
COPY requirements.lock ./
RUN python -m pip install --no-deps -r requirements.lock
COPY pyproject.toml README.md ./
COPY bench_server ./bench_server
COPY automation ./automation
COPY configs ./configs
COPY docker/bench.toml ./docker/bench.toml
RUN python -m pip install --no-deps . \
    && useradd --create-home --uid 10001 bench \
    && mkdir /data && chown bench /data

USER 10001
WORKDIR /data
# the numba kernel compiles on first start (~5 s) into the package's __pycache__ unless
# NUMBA_CACHE_DIR points somewhere writable
ENV NUMBA_CACHE_DIR=/data/numba-cache
EXPOSE 5020 4840 29536 5556 5557
ENTRYPOINT ["bench-server", "run"]
CMD ["--config", "/opt/bench-server/docker/bench.toml"]
