# The planner needs no Kubernetes API access: its own account, with no token mounted.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: offdyn-planner
  labels:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: planner
automountServiceAccountToken: false
