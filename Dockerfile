# One image definition for every service: docker build --build-arg SERVICE=<name> -t favorite/<name> .
# SERVICE is a target of deploy/install.toml (gateway, grounding, keyframe, inbetween, ingest); the
# packages come from scripts/install.py, which `make setup` runs too (the dev target), so an image
# installs what the local install has, pin for pin.  python slim, non-root, with a healthcheck.
FROM python:3.11-slim
ARG SERVICE
# torch's CPU wheels (the images run no CUDA); empty: PyPI's
ARG PIP_TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG PIP_EXTRA_INDEX_URL=""
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 OMP_NUM_THREADS=1 FAVOR_SERVICE=${SERVICE} PIP_NO_CACHE_DIR=1 \
    PIP_TORCH_INDEX_URL=${PIP_TORCH_INDEX_URL} PIP_EXTRA_INDEX_URL=${PIP_EXTRA_INDEX_URL}
WORKDIR /src
COPY deploy/install.toml deploy/install.toml
COPY scripts/install.py scripts/install.py
RUN test -n "$SERVICE" || { echo "build with --build-arg SERVICE=<a target of deploy/install.toml>"; exit 1; }; \
    apt_packages="$(python scripts/install.py apt "$SERVICE")" && \
    if [ -n "$apt_packages" ]; then \
        apt-get update -qq && \
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $apt_packages && \
        rm -rf /var/lib/apt/lists/*; \
    fi
COPY pyproject.toml README.m[d] ./
COPY shared ./shared
COPY gateway ./gateway
COPY services ./services
RUN python scripts/install.py pip "$SERVICE" --project /src && rm -rf /src /root/.cache
RUN useradd --create-home --uid 10001 favor
USER favor
WORKDIR /home/favor
# the URL is the service's own (gateway /readyz, a worker's /healthz on its health port)
HEALTHCHECK --interval=10s --timeout=4s --retries=5 CMD ["python", "-m", "services.healthcheck"]
CMD ["python", "-m", "services"]
EXPOSE 8000
