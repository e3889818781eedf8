apiVersion: apps/v1
kind: Deployment
metadata:
  name: ingest
spec:
  replicas: 1   # KEDA owns the count (ScaledObject below)
  selector:
    matchLabels: {app.kubernetes.io/name: ingest}
  template:
    metadata:
      labels: {app.kubernetes.io/name: ingest}
    spec:
      # SIGTERM stops reading and lets the stage in progress finish: the grace covers one stage
      terminationGracePeriodSeconds: 600
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: ingest
          image: favorite/ingest:0.1.0
          envFrom:
            - configMapRef: {name: favor-config}
          env:
            - {name: FAVOR_INGEST_HEALTH_HOST, value: 0.0.0.0}
            - {name: FAVOR_INGEST_HEALTH_PORT, value: "8084"}
            # the pod name is this replica's consumer name; a replaced pod's entries are reclaimed
            - name: FAVOR_REPLICA_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          ports: [{name: health, containerPort: 8084}]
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
            requests: {cpu: "1000m", memory: 1Gi}
            limits: {memory: 4Gi}   # a 64 MB capture, its fit and its outputs
          securityContext: {allowPrivilegeEscalation: false}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: ingest
spec:
  maxUnavailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: ingest}
---
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: ingest
spec:
  scaleTargetRef: {name: ingest}
  minReplicaCount: 1
  maxReplicaCount: 8
  pollingInterval: 10
  cooldownPeriod: 300
  triggers:
    - type: redis-streams
      metadata:
        addressFromEnv: FAVOR_REDIS_ADDRESS
        stream: "favor:stream:ingest"
        consumerGroup: ingest-svc
        lagCount: "2"
