apiVersion: apps/v1
kind: Deployment
metadata:
  name: export
spec:
  replicas: 1   # KEDA owns the count (ScaledObject below)
  selector:
    matchLabels: {app.kubernetes.io/name: export}
  template:
    metadata:
      labels: {app.kubernetes.io/name: export}
    spec:
      # SIGTERM stops reading and lets the conversion in progress finish (seconds); the grace covers it
      terminationGracePeriodSeconds: 300
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: export
          image: favorite/export:0.1.0
          envFrom:
            - configMapRef: {name: favor-config}
          env:
            - {name: FAVOR_EXPORT_HEALTH_HOST, value: 0.0.0.0}
            - {name: FAVOR_EXPORT_HEALTH_PORT, value: "8085"}
            # the pod name is this replica's consumer name; a replaced pod's entries are reclaimed
            - name: FAVOR_REPLICA_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          ports: [{name: health, containerPort: 8085}]
          startupProbe:
            httpGet: {path: /healthz, port: health}
            periodSeconds: 5
            failureThreshold: 30
          readinessProbe:
            httpGet: {path: /readyz, port: health}
            periodSeconds: 10
          livenessProbe:
            httpGet: {path: /healthz, port: health}
            periodSeconds: 20
            failureThreshold: 3
          resources:
            requests: {cpu: "500m", memory: 1Gi}
            limits: {memory: 2Gi}   # the body model and one motion's files (a 600-frame GLB is ~10 MB)
          securityContext: {allowPrivilegeEscalation: false}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: export
spec:
  maxUnavailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: export}
---
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: export
spec:
  scaleTargetRef: {name: export}
  minReplicaCount: 1
  maxReplicaCount: 8
  pollingInterval: 10
  cooldownPeriod: 300
  triggers:
    - type: redis-streams
      metadata:
        addressFromEnv: FAVOR_REDIS_ADDRESS
        stream: "favor:stream:export"
        consumerGroup: export-svc
        lagCount: "4"
