# FAVORITE on Kubernetes: Redis, the gateway and one Deployment per stage (rearrange's three,
# ingest, export), each worker scaled by KEDA on its stream's lag.  Build: kubectl kustomize deploy/overlays/production
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs: {app.kubernetes.io/part-of: favorite}
    includeSelectors: false
resources:
  - config.yaml
  - redis.yaml
  - gateway.yaml
  - grounding.yaml
  - keyframe.yaml
  - inbetween.yaml
  - ingest.yaml
  - export.yaml
