# Headless Service governing the StatefulSet (stable DNS shearfarm-coordinator-0.shearfarm-coordinator)
# and a ClusterIP Service for workers, the CLI and grpcurl
# (kubectl -n shearfarm port-forward svc/shearfarm-api 50051).
apiVersion: v1
kind: Service
metadata:
  name: shearfarm-coordinator
  namespace: shearfarm
  labels:
    app.kubernetes.io/name: shearfarm-coordinator
    app.kubernetes.io/part-of: shearfarm
spec:
  clusterIP: None
  # Workers and probes must reach the pod before it reports ready only through this name.
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: shearfarm-coordinator
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
---
apiVersion: v1
kind: Service
metadata:
  name: shearfarm-api
  namespace: shearfarm
  labels:
    app.kubernetes.io/name: shearfarm-coordinator
    app.kubernetes.io/part-of: shearfarm
  annotations:
    prometheus.io/scrape: "true"
    prometheus.io/port: "9090"
    prometheus.io/path: /metrics
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: shearfarm-coordinator
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
