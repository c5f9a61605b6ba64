apiVersion: v1
kind: Namespace
metadata:
  name: offdyn-experiments
  labels:
    pod-security.kubernetes.io/enforce: restricted
