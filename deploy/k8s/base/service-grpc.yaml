# Headless: DNS for offdyn-planner returns one A record per ready pod, so gRPC clients balance
# over the pods themselves (one HTTP/2 connection each) instead of pinning one connection to a
# virtual IP. Clients use dns:///offdyn-planner.<namespace>.svc.cluster.local:50051 and
# re-resolve when the server closes a connection at its max connection age.
apiVersion: v1
kind: Service
metadata:
  name: offdyn-planner
  labels:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: planner
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: planner
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
