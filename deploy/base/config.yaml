apiVersion: v1
kind: ConfigMap
metadata:
  name: favor-config
data:
  FAVOR_REDIS_URL: redis://redis:6379/0
  FAVOR_REDIS_ADDRESS: redis:6379          # KEDA's redis-streams trigger wants host:port
  # A managed Redis over TLS: FAVOR_REDIS_URL rediss://host:port/0, and FAVOR_REDIS_CA_FILE (and
  # FAVOR_REDIS_CERT_FILE / FAVOR_REDIS_KEY_FILE for mutual TLS) pointing at a mounted Secret;
  # an ACL user: FAVOR_REDIS_USERNAME here, FAVOR_REDIS_PASSWORD in favor-secrets (docs/services.md)
  FAVOR_QUEUE_MAX_DELIVERIES: "3"
  FAVOR_QUEUE_LEASE_S: "30"
  FAVOR_QUEUE_JOB_TTL_S: "604800"
  FAVOR_GATEWAY_STAGES: grounding,keyframe,inbetween
  FAVOR_GATEWAY_RATE_LIMIT_PER_MINUTE: "600"
  FAVOR_GATEWAY_MAX_CAPTURE_BYTES: "67108864"   # 64 MiB per POST /captures (held in Redis with the job)
  FAVOR_GATEWAY_EXPORT_TIMEOUT_S: "120"         # an export waits this long for the export worker (503 after)
  FAVOR_INGEST_MAX_FRAMES: "180000"             # 15 min at 200 Hz
  # the images carry these: a worker missing one exits 78 instead of serving without it
  FAVOR_GROUNDING_REQUIRE: renderer,embeddings
  FAVOR_KEYFRAME_REQUIRE: body_model
  FAVOR_INBETWEEN_REQUIRE: body_model
  FAVOR_INGEST_REQUIRE: body_model
  FAVOR_EXPORT_REQUIRE: body_model
  OMP_NUM_THREADS: "1"
---
apiVersion: v1
kind: Secret
metadata:
  name: favor-secrets
type: Opaque
stringData:
  # comma-separated API keys; replace in an overlay (or with an external secret) before use
  FAVOR_GATEWAY_API_KEYS: ""
