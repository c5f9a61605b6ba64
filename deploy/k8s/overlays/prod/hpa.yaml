apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: offdyn-planner
spec:
  minReplicas: 3
  maxReplicas: 12
