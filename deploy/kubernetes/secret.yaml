# The database URL and the API token, read by every crashfit pod. Replace both values before
# applying (or create the Secret with `kubectl create secret generic crashfit ...`).
apiVersion: v1
kind: Secret
metadata:
  name: crashfit
  labels:
    app.kubernetes.io/name: crashfit
type: Opaque
stringData:
  database-url: postgres://crashfit:CHANGE-ME@postgres.example.internal:5432/crashfit
  token: CHANGE-ME
