# API-only instances (`serve --workers 0`): they validate and queue jobs, answer reads and stream
# events from the shared store. Any of them can serve any request, so they scale freely.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: crashfit-api
  labels:
    app.kubernetes.io/name: crashfit
    app.kubernetes.io/component: api
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: crashfit
      app.kubernetes.io/component: api
  template:
    metadata:
      labels:
        app.kubernetes.io/name: crashfit
        app.kubernetes.io/component: api
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: crashfit
          image: crashfit:0.1.0
          args: ["serve", "--addr", "0.0.0.0:8080", "--workers", "0", "--log-format", "json"]
          ports:
            - name: http
              containerPort: 8080
          env:
            - name: CRASHFIT_DATABASE_URL
              valueFrom:
                secretKeyRef:
                  name: crashfit
                  key: database-url
            - name: CRASHFIT_TOKEN
              valueFrom:
                secretKeyRef:
                  name: crashfit
                  key: token
          # Ready only while the job store answers (/healthz writes and reads back a token);
          # alive while the process listens, so a database outage does not restart every pod.
          readinessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            tcpSocket:
              port: http
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests:
              cpu: 100m
              memory: 128Mi
            limits:
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
