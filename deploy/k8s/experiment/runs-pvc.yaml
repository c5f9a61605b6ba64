# Shared run directories: every index writes /runs/<run>, the report Job reads them all. Pods of
# the Job run on many nodes at once, so the claim needs a ReadWriteMany storage class (NFS,
# CephFS, EFS, Filestore, Azure Files); set storageClassName to yours if it is not the default.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: offdyn-runs
  labels:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: experiment
spec:
  accessModes:
    - ReadWriteMany
  resources:
    requests:
      storage: 50Gi
