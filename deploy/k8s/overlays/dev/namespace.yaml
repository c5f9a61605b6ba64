apiVersion: v1
kind: Namespace
metadata:
  name: offdyn-dev
  labels:
    pod-security.kubernetes.io/enforce: restricted
