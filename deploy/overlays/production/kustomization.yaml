# Production: its own namespace, released image tags, more gateway replicas, a higher ceiling
# for the heavy stages.  API keys come from a secret managed outside this repository.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: favorite
resources:
  - namespace.yaml
  - ../../base
images:
  - {name: favorite/gateway, newTag: "0.1.0"}
  - {name: favorite/grounding, newTag: "0.1.0"}
  - {name: favorite/keyframe, newTag: "0.1.0"}
  - {name: favorite/inbetween, newTag: "0.1.0"}
  - {name: favorite/ingest, newTag: "0.1.0"}
  - {name: favorite/export, newTag: "0.1.0"}
replicas:
  - {name: gateway, count: 3}
patches:
  - target: {group: keda.sh, kind: ScaledObject, name: "keyframe|inbetween"}
    patch: |-
      - op: replace
        path: /spec/maxReplicaCount
        value: 16
  - target: {kind: Deployment, name: "keyframe|inbetween"}
    patch: |-
      - op: replace
        path: /spec/template/spec/containers/0/resources/requests/cpu
        value: "2"
