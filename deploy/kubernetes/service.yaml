# The API instances behind one name; put an Ingress or a LoadBalancer in front as the cluster does.
apiVersion: v1
kind: Service
metadata:
  name: crashfit-api
  labels:
    app.kubernetes.io/name: crashfit
spec:
  selector:
    app.kubernetes.io/name: crashfit
    app.kubernetes.io/component: api
  ports:
    - name: http
      port: 80
      targetPort: http
