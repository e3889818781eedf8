# The whole stack: Redis, the gateway and one service per pipeline stage (docs/contracts.md#services):
# rearrange (grounding, keyframe, inbetween), ingest (captures) and export (the gateway's file exports).
#   docker compose up --build            (gateway on 127.0.0.1:${FAVOR_GATEWAY_PORT:-8000})
#   docker compose up --scale keyframe=3
# `make up` runs the same commands and environment as local processes (scripts/localrun.py reads
# this file): it sets FAVOR_BIND_HOST=127.0.0.1 and FAVOR_REDIS_URL=redis://127.0.0.1:6379/0 unless given.
# No container_name anywhere, so every worker scales.

x-worker: &worker
  restart: on-failure
  depends_on:
    redis:
      condition: service_healthy
  # SIGTERM lets the stage in progress finish; the grace period covers the longest stage
  stop_grace_period: 10m

x-queue-env: &queue-env
  FAVOR_REDIS_URL: ${FAVOR_REDIS_URL:-redis://redis:6379/0}
  # a TLS Redis (rediss:// URL) and/or an ACL user (favor.queue.connection.RedisSettings); empty: unset
  FAVOR_REDIS_CA_FILE: ${FAVOR_REDIS_CA_FILE:-}
  FAVOR_REDIS_CERT_FILE: ${FAVOR_REDIS_CERT_FILE:-}
  FAVOR_REDIS_KEY_FILE: ${FAVOR_REDIS_KEY_FILE:-}
  FAVOR_REDIS_USERNAME: ${FAVOR_REDIS_USERNAME:-}
  FAVOR_REDIS_PASSWORD: ${FAVOR_REDIS_PASSWORD:-}
  FAVOR_QUEUE_MAX_DELIVERIES: ${FAVOR_QUEUE_MAX_DELIVERIES:-3}
  FAVOR_QUEUE_LEASE_S: ${FAVOR_QUEUE_LEASE_S:-30}
  FAVOR_QUEUE_JOB_TTL_S: ${FAVOR_QUEUE_JOB_TTL_S:-604800}
  OMP_NUM_THREADS: ${OMP_NUM_THREADS:-1}

services:
  redis:
    image: redis:7.4.2-alpine
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", ""]
    restart: unless-stopped
    volumes: ["redis-data:/data"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10

  gateway:
    build: {context: ., dockerfile: Dockerfile, args: {SERVICE: gateway}}
    command: ["python", "-m", "gateway"]
    restart: unless-stopped
    depends_on:
      redis:
        condition: service_healthy
    environment:
      <<: *queue-env
      FAVOR_GATEWAY_HOST: ${FAVOR_BIND_HOST:-0.0.0.0}
      FAVOR_GATEWAY_PORT: ${FAVOR_GATEWAY_PORT:-8000}
      FAVOR_GATEWAY_STAGES: ${FAVOR_STAGES:-grounding,keyframe,inbetween}
      FAVOR_GATEWAY_API_KEYS: ${FAVOR_GATEWAY_API_KEYS:-}
      FAVOR_GATEWAY_RATE_LIMIT_PER_MINUTE: ${FAVOR_GATEWAY_RATE_LIMIT_PER_MINUTE:-600}
      FAVOR_GATEWAY_CORS_ORIGINS: ${FAVOR_GATEWAY_CORS_ORIGINS:-}
      FAVOR_GATEWAY_MAX_CAPTURE_BYTES: ${FAVOR_GATEWAY_MAX_CAPTURE_BYTES:-67108864}
      FAVOR_GATEWAY_EXPORT_TIMEOUT_S: ${FAVOR_GATEWAY_EXPORT_TIMEOUT_S:-120}
    ports: ["127.0.0.1:${FAVOR_GATEWAY_PORT:-8000}:${FAVOR_GATEWAY_PORT:-8000}"]
    healthcheck:
      test: ["CMD", "python", "-m", "services.healthcheck", "http://127.0.0.1:${FAVOR_GATEWAY_PORT:-8000}/readyz"]
      interval: 10s
      timeout: 4s
      retries: 5

  grounding:
    <<: *worker
    build: {context: ., dockerfile: Dockerfile, args: {SERVICE: grounding}}
    command: ["python", "-m", "services.grounding.app"]
    environment:
      <<: *queue-env
      FAVOR_GROUNDING_HEALTH_HOST: ${FAVOR_BIND_HOST:-0.0.0.0}
      FAVOR_GROUNDING_HEALTH_PORT: ${FAVOR_GROUNDING_HEALTH_PORT:-8081}
      FAVOR_GROUNDING_STAGE_MODULES: ${FAVOR_STAGE_MODULES:-}
      # capabilities that must be there or the worker exits 78 (renderer,embeddings,detector,body_model)
      FAVOR_GROUNDING_REQUIRE: ${FAVOR_GROUNDING_REQUIRE:-}
    healthcheck:
      test: ["CMD", "python", "-m", "services.healthcheck", "http://127.0.0.1:${FAVOR_GROUNDING_HEALTH_PORT:-8081}/healthz"]
      interval: 10s
      timeout: 4s
      retries: 5

  keyframe:
    <<: *worker
    build: {context: ., dockerfile: Dockerfile, args: {SERVICE: keyframe}}
    command: ["python", "-m", "services.keyframe.app"]
    environment:
      <<: *queue-env
      FAVOR_KEYFRAME_HEALTH_HOST: ${FAVOR_BIND_HOST:-0.0.0.0}
      FAVOR_KEYFRAME_HEALTH_PORT: ${FAVOR_KEYFRAME_HEALTH_PORT:-8082}
      FAVOR_KEYFRAME_STAGE_MODULES: ${FAVOR_STAGE_MODULES:-}
      # capabilities that must be there or the worker exits 78 (renderer,embeddings,detector,body_model)
      FAVOR_KEYFRAME_REQUIRE: ${FAVOR_KEYFRAME_REQUIRE:-}
    healthcheck:
      test: ["CMD", "python", "-m", "services.healthcheck", "http://127.0.0.1:${FAVOR_KEYFRAME_HEALTH_PORT:-8082}/healthz"]
      interval: 10s
      timeout: 4s
      retries: 5

  inbetween:
    <<: *worker
    build: {context: ., dockerfile: Dockerfile, args: {SERVICE: inbetween}}
    command: ["python", "-m", "services.inbetween.app"]
    environment:
      <<: *queue-env
      FAVOR_INBETWEEN_HEALTH_HOST: ${FAVOR_BIND_HOST:-0.0.0.0}
      FAVOR_INBETWEEN_HEALTH_PORT: ${FAVOR_INBETWEEN_HEALTH_PORT:-8083}
      FAVOR_INBETWEEN_STAGE_MODULES: ${FAVOR_STAGE_MODULES:-}
      # capabilities that must be there or the worker exits 78 (renderer,embeddings,detector,body_model)
      FAVOR_INBETWEEN_REQUIRE: ${FAVOR_INBETWEEN_REQUIRE:-}
    healthcheck:
      test: ["CMD", "python", "-m", "services.healthcheck", "http://127.0.0.1:${FAVOR_INBETWEEN_HEALTH_PORT:-8083}/healthz"]
      interval: 10s
      timeout: 4s
      retries: 5

  # the ingest pipeline's one stage (POST /captures): capture file in, fitted sequence out
  ingest:
    <<: *worker
    build: {context: ., dockerfile: Dockerfile, args: {SERVICE: ingest}}
    command: ["python", "-m", "services.ingest.app"]
    environment:
      <<: *queue-env
      FAVOR_INGEST_HEALTH_HOST: ${FAVOR_BIND_HOST:-0.0.0.0}
      FAVOR_INGEST_HEALTH_PORT: ${FAVOR_INGEST_HEALTH_PORT:-8084}
      FAVOR_INGEST_STAGE_MODULES: ${FAVOR_STAGE_MODULES:-}
      # capabilities that must be there or the worker exits 78 (renderer,embeddings,detector,body_model)
      FAVOR_INGEST_REQUIRE: ${FAVOR_INGEST_REQUIRE:-}
      FAVOR_INGEST_MAX_FRAMES: ${FAVOR_INGEST_MAX_FRAMES:-180000}
    healthcheck:
      test: ["CMD", "python", "-m", "services.healthcheck", "http://127.0.0.1:${FAVOR_INGEST_HEALTH_PORT:-8084}/healthz"]
      interval: 10s
      timeout: 4s
      retries: 5

  # the gateway's exports (motion.glb|npz|bvh|usdz, POST /exports/glb): the export pipeline's one
  # stage skins the body model here, so the gateway image carries no torch
  export:
    <<: *worker
    build: {context: ., dockerfile: Dockerfile, args: {SERVICE: export}}
    command: ["python", "-m", "services.export.app"]
    environment:
      <<: *queue-env
      FAVOR_EXPORT_HEALTH_HOST: ${FAVOR_BIND_HOST:-0.0.0.0}
      FAVOR_EXPORT_HEALTH_PORT: ${FAVOR_EXPORT_HEALTH_PORT:-8085}
      FAVOR_EXPORT_STAGE_MODULES: ${FAVOR_STAGE_MODULES:-}
      # capabilities that must be there or the worker exits 78 (body_model)
      FAVOR_EXPORT_REQUIRE: ${FAVOR_EXPORT_REQUIRE:-}
    healthcheck:
      test: ["CMD", "python", "-m", "services.healthcheck", "http://127.0.0.1:${FAVOR_EXPORT_HEALTH_PORT:-8085}/healthz"]
      interval: 10s
      timeout: 4s
      retries: 5

volumes:
  redis-data: {}
