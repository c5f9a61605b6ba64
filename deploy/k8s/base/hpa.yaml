# Scale on CPU: the planner is CPU-bound (K guided denoising passes per batch on the model
# thread), so CPU utilisation of the 2-core request tracks load. Scale down slowly: a new pod
# pays model loading and warm-up before it is ready.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: offdyn-planner
  labels:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: planner
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: offdyn-planner
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 30
    scaleDown:
      stabilizationWindowSeconds: 300
