# One image for every hdt service; compose picks the command (docker/compose.yaml).
#   docker build -f docker/Dockerfile -t hdt:latest .
# Two stages: the builder has the compilers and pip's caches, the final image only the virtual
# environment, the package, the shipped models and the bundled sample data, and runs as a user.

# ---------------------------------------------------------------- builder --
FROM python:3.11-slim-bookworm AS builder
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/hdt
COPY requirements.lock pyproject.toml README.md ./
# As the Makefile installs: the build tools at the lock's versions, then torch alone from PyTorch's CPU
# index (--no-deps: its dependencies are in the lock; PyPI's default Linux build is the multi-GB CUDA
# one), then the lock, then the project itself.
RUN python -m venv /opt/venv \
 && /opt/venv/bin/pip install $(grep -E '^(pip|setuptools|wheel)==' requirements.lock) \
 && /opt/venv/bin/pip install --no-deps --index-url https://download.pytorch.org/whl/cpu \
        $(grep -E '^torch==' requirements.lock) \
 && /opt/venv/bin/pip install -r requirements.lock
COPY hdt_service ./hdt_service
COPY models ./models
COPY pose_data ./pose_data
RUN /opt/venv/bin/pip install --no-deps --no-build-isolation -e . \
 && find /opt/venv /opt/hdt -name __pycache__ -prune -exec rm -rf {} +

# ------------------------------------------------------------------ final --
FROM python:3.11-slim-bookworm
# Runtime libraries only: OSMesa for MuJoCo's offscreen rendering, GL and GLib for OpenCV.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libosmesa6 libgl1 libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --create-home --home-dir /home/hdt hdt \
 && mkdir -p /data \
 && chown hdt:hdt /data
COPY --from=builder /opt/venv /opt/venv
COPY --from=builder /opt/hdt /opt/hdt
WORKDIR /opt/hdt
ENV PATH=/opt/venv/bin:$PATH PYTHONUNBUFFERED=1 MUJOCO_GL=osmesa \
    HDT_MODELS_DIR=/opt/hdt/models HDT_DATA_DIR=/data HDT_API__DB=/data/api/hdt.db \
    HDT_ZENOH_MODE=client HDT_ZENOH_CONNECT=tcp/zenoh:7447 \
    HDT_SERVICE=twin \
    NUMBA_CACHE_DIR=/opt/hdt/.cache/numba HDT_OBJECTS_CACHE=/opt/hdt/.cache/objects
# The planner's and the object estimator's numba kernels compiled and the object codebooks built into the
# image (hdt warm-up, about a minute): a new container then starts warm instead of compiling first. The
# caches belong to the user, which numba needs to use them (and to add a kernel compiled for another CPU).
RUN hdt warm-up && chown -R hdt:hdt /opt/hdt/.cache
USER hdt
VOLUME ["/data"]
# Healthy while the service's liveliness token hdt/<cell>/alive/<HDT_SERVICE> is on the bus (the API: its
# /readyz answers 200). Compose sets HDT_SERVICE per container.
# The start period covers a new container's first start: numba compiles, codebooks are built (docs/deployment.md).
HEALTHCHECK --interval=10s --timeout=8s --start-period=180s --retries=3 \
    CMD hdt health "$HDT_SERVICE"
ENTRYPOINT ["hdt"]
CMD ["--help"]
