# Spread replicas over zones as well as nodes (the base spreads over nodes), so one zone's
# outage leaves planners serving.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: offdyn-planner
spec:
  template:
    spec:
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: topology.kubernetes.io/zone
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: offdyn
              app.kubernetes.io/component: planner
