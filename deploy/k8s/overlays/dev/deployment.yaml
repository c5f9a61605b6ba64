# Smaller pods for a laptop cluster; plans take about twice as long on one core.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: offdyn-planner
spec:
  template:
    spec:
      containers:
        - name: planner
          env:
            - name: OFFDYN_LOG
              value: debug
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              memory: 2Gi
