# Add workers while the running jobs keep their cores busy. Jobs are CPU-bound, so CPU use is a
# fair proxy for queue pressure; scaling on crashfit_jobs_queued from /metrics instead needs a
# custom-metrics adapter (Prometheus Adapter, KEDA).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: crashfit-worker
  labels:
    app.kubernetes.io/name: crashfit
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: crashfit-worker
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
