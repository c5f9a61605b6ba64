apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: offdyn-planner
spec:
  minReplicas: 1
  maxReplicas: 2
