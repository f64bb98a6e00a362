# EgoEngine CPU worker image. Build from the repository root:
#   docker build -f docker/Dockerfile -t egoengine:cpu .
FROM python:3.11-slim

# Index to take torch from. Leave empty to use pip's default index; for a slim image point
# it at PyTorch's CPU wheel index, e.g. --build-arg TORCH_INDEX_URL=<cpu wheel index>
# (the default index resolves torch to a multi-GB CUDA build).
ARG TORCH_INDEX_URL=""

ENV MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1

# EGL/GL for offscreen MuJoCo rendering, glib for OpenCV, ffmpeg for video tools.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libgl1 libglib2.0-0 ffmpeg \
 && rm -rf /var/lib/apt/lists/*

# torch first and alone, so that `pip install .` finds the pin already satisfied.
RUN if [ -n "$TORCH_INDEX_URL" ]; then \
      pip install --index-url "$TORCH_INDEX_URL" torch==2.13.0; \
    else \
      pip install torch==2.13.0; \
    fi

WORKDIR /opt/egoengine
COPY pyproject.toml README.md prefect.yaml ./
COPY engine ./engine
COPY tasks ./tasks
COPY flows ./flows
COPY configs ./configs
# the s3 extra (s3fs): a worker can commit into a store on object storage (--store s3://...)
RUN pip install '.[s3]'

ENTRYPOINT ["egoengine"]
CMD ["--help"]
