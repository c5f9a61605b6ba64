# At most one planner pod down at a time through voluntary disruptions (node drains, upgrades).
# maxUnavailable rather than minAvailable, so a one-replica dev deployment can still be drained.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: offdyn-planner
  labels:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: planner
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: offdyn
      app.kubernetes.io/component: planner
