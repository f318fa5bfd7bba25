# One image for every hdt service; compose picks the command.
FROM python:3.11-slim-bookworm

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 MUJOCO_GL=osmesa \
    HDT_ZENOH_MODE=client HDT_ZENOH_CONNECT=tcp/zenoh:7447
RUN apt-get update \
 && apt-get install -y --no-install-recommends libosmesa6 libgl1 libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/hdt
COPY requirements.lock pyproject.toml README.md ./
# torch's CPU wheel comes from PyTorch's CPU index; PyPI's default build is the multi-GB CUDA one.
RUN pip install --extra-index-url https://download.pytorch.org/whl/cpu -r requirements.lock
COPY hdt_service ./hdt_service
COPY models ./models
COPY pose_data ./pose_data
RUN pip install --no-deps --no-build-isolation -e .

ENV HDT_MODELS_DIR=/opt/hdt/models
ENTRYPOINT ["hdt"]
CMD ["--help"]
