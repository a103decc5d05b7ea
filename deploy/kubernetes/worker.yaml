# Compute workers (`crashfit worker`): each claims jobs from the store, renews their leases and
# writes results back. One job slot per pod with one core, so the autoscaler's CPU signal is the
# load of the running jobs. A pod lost mid-job (node failure, OOM kill) loses its lease; the job is
# re-queued and rerun by another pod (docs/service.md, "Several instances on one PostgreSQL database").
apiVersion: apps/v1
kind: Deployment
metadata:
  name: crashfit-worker
  labels:
    app.kubernetes.io/name: crashfit
    app.kubernetes.io/component: worker
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: crashfit
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: crashfit
        app.kubernetes.io/component: worker
    spec:
      terminationGracePeriodSeconds: 15
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: crashfit
          image: crashfit:0.1.0
          args: ["worker", "--workers", "1", "--log-format", "json"]
          env:
            - name: CRASHFIT_DATABASE_URL
              valueFrom:
                secretKeyRef:
                  name: crashfit
                  key: database-url
          resources:
            requests:
              cpu: "1"
              memory: 256Mi
            limits:
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
