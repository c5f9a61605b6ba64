# A normal ClusterIP Service for the HTTP admin port: Prometheus /metrics, /live, /ready.
apiVersion: v1
kind: Service
metadata:
  name: offdyn-planner-metrics
  labels:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: planner
  annotations:
    prometheus.io/scrape: "true"
    prometheus.io/port: "9090"
    prometheus.io/path: /metrics
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: planner
  ports:
    - name: metrics
      port: 9090
      targetPort: metrics
      protocol: TCP
