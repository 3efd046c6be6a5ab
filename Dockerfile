# syntax=docker/dockerfile:1
#
# One image for every pgg service (gateway, grounding, perception,
# augmentation); PGG_SERVICE picks which one the default command starts, and
# docker-compose.yml / deploy/k8s give each its explicit uvicorn command.
#
#   docker build -t pgg:local .
#   docker run --rm -p 8080:8080 -p 50051:50051 pgg:local            # gateway, embedded stages
#   docker run --rm -e PGG_SERVICE=grounding -e PGG_PORT=8081 pgg:local
#
# The torch extra is deliberately not installed: the services need no torch
# (perception backends run on onnxruntime/OpenCV), and a torch wheel would add
# gigabytes to the image.

ARG PYTHON_IMAGE=python:3.11-slim

# ---- builder: resolve and install the project into a self-contained venv ----
FROM ${PYTHON_IMAGE} AS builder

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1

RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH

WORKDIR /src
# Metadata first, so a code change does not invalidate the pip upgrade layer.
COPY pyproject.toml README.md ./
RUN pip install --upgrade pip setuptools wheel
COPY pgg ./pgg
COPY services ./services
# Non-editable install: pgg/, services/ and the bundled map (pgg/data/*,
# package data) all land in the venv's site-packages, so the runtime stage
# needs nothing but the venv.
RUN pip install . \
 && python -c "import pgg, services, pgg.osm; print('pgg installed')"

# ---- runtime: slim image, venv only, non-root ----
FROM ${PYTHON_IMAGE} AS runtime

ARG PGG_SERVICE=gateway

LABEL org.opencontainers.image.title="pgg" \
      org.opencontainers.image.description="Physico-geospatial grounding service" \
      org.opencontainers.image.licenses="Apache-2.0"

ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PGG_SERVICE=${PGG_SERVICE} \
    PGG_HOST=0.0.0.0 \
    PGG_PORT=8080 \
    PGG_GRPC_PORT=50051

RUN groupadd --system --gid 10001 pgg \
 && useradd --system --uid 10001 --gid pgg --home-dir /app --shell /usr/sbin/nologin pgg \
 && mkdir -p /app /maps \
 && chown pgg:pgg /app /maps

COPY --from=builder /opt/venv /opt/venv
# Fail the build, not the first request, when a shared library is missing on slim.
RUN python -c "import cv2, osmium, pyproj, shapely, grpc, redis, pgg, services"

WORKDIR /app
USER 10001:10001

# 8080 REST (gateway; the stages listen on 8081-8083 via PGG_PORT), 50051 gRPC.
EXPOSE 8080 50051

# No curl in slim: urllib exits non-zero on a refused connection or a non-2xx.
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('PGG_PORT', '8080') + '/healthz', timeout=2)"]

# exec: uvicorn becomes PID 1 and receives SIGTERM for a graceful shutdown.
CMD ["sh", "-c", "exec uvicorn \"services.${PGG_SERVICE}.app:create_app\" --factory --host \"${PGG_HOST}\" --port \"${PGG_PORT}\""]
