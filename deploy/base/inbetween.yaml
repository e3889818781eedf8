apiVersion: apps/v1
kind: Deployment
metadata:
  name: inbetween
spec:
  replicas: 1   # KEDA owns the count (ScaledObject below)
  selector:
    matchLabels: {app.kubernetes.io/name: inbetween}
  template:
    metadata:
      labels: {app.kubernetes.io/name: inbetween}
    spec:
      # SIGTERM stops reading and lets the stage in progress finish: the grace covers one stage
      terminationGracePeriodSeconds: 600
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: inbetween
          image: favorite/inbetween:0.1.0
          envFrom:
            - configMapRef: {name: favor-config}
          env:
            - {name: FAVOR_INBETWEEN_HEALTH_HOST, value: 0.0.0.0}
            - {name: FAVOR_INBETWEEN_HEALTH_PORT, value: "8083"}
            # the pod name is this replica's consumer name; a replaced pod's entries are reclaimed
            - name: FAVOR_REPLICA_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          ports: [{name: health, containerPort: 8083}]
          startupProbe:
            httpGet: {path: /healthz, port: health}
            periodSeconds: 5
            failureThreshold: 60   # model loading
          readinessProbe:
            httpGet: {path: /readyz, port: health}
            periodSeconds: 10
          livenessProbe:
            httpGet: {path: /healthz, port: health}
            periodSeconds: 20
            failureThreshold: 3
          resources:
            requests: {cpu: "1000m", memory: 1Gi}
            limits: {memory: 3Gi}
          securityContext: {allowPrivilegeEscalation: false}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: inbetween
spec:
  maxUnavailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: inbetween}
---
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: inbetween
spec:
  scaleTargetRef: {name: inbetween}
  minReplicaCount: 1
  maxReplicaCount: 8
  pollingInterval: 10
  cooldownPeriod: 300
  triggers:
    - type: redis-streams
      metadata:
        addressFromEnv: FAVOR_REDIS_ADDRESS
        stream: "favor:stream:inbetween"
        consumerGroup: inbetween-svc
        lagCount: "4"
