# Ingest worker image (ezc3d included: the ingest extra): python slim, this service's extras only, non-root, with a healthcheck.
# Build from the repository root: docker build -f services/ingest/Dockerfile .
FROM python:3.11-slim AS build
ARG PIP_EXTRA_INDEX_URL=""
WORKDIR /src
COPY pyproject.toml README.m[d] ./
COPY shared ./shared
COPY gateway ./gateway
COPY services ./services
RUN pip wheel --no-cache-dir --wheel-dir /wheels ".[worker,ingest]"

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 OMP_NUM_THREADS=1
RUN useradd --create-home --uid 10001 favor
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir --no-index --find-links /wheels /wheels/*.whl && rm -rf /wheels
USER favor
WORKDIR /home/favor
HEALTHCHECK --interval=10s --timeout=4s --retries=5 CMD ["python", "-m", "services.healthcheck", "http://127.0.0.1:8084/healthz"]
CMD ["python", "-m", "services.ingest.app"]
