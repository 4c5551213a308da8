# Two Services over the same pods:
# - walkgen: ClusterIP, for an L7 proxy (nginx, Envoy, a service mesh) in front of the pods.
#   A plain gRPC client pointed at it balances per connection, not per call (see README.md).
# - walkgen-headless: no cluster IP; DNS returns every ready pod IP, for gRPC clients that
#   balance themselves: target dns:///walkgen-headless.<ns>.svc.cluster.local:50051 with
#   the round_robin policy.
apiVersion: v1
kind: Service
metadata:
  name: walkgen
  labels:
    app.kubernetes.io/name: walkgen
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: walkgen
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
    - name: metrics
      port: 9090
      targetPort: metrics
      appProtocol: http
---
apiVersion: v1
kind: Service
metadata:
  name: walkgen-headless
  labels:
    app.kubernetes.io/name: walkgen
spec:
  clusterIP: None
  # Only ready pods: a warming-up or draining replica must not get new calls.
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: walkgen
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
