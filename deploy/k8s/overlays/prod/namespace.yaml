apiVersion: v1
kind: Namespace
metadata:
  name: offdyn
  labels:
    pod-security.kubernetes.io/enforce: restricted
