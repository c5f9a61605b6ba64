# Development: one namespace, the locally built image (e.g. `kind load docker-image offdyn:dev`),
# one to two replicas with a 1-CPU request, debug logs.
#   kubectl apply -k deploy/k8s/overlays/dev
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: offdyn-dev
resources:
  - namespace.yaml
  - ../../base
images:
  - name: offdyn
    newTag: dev
patches:
  - path: deployment.yaml
  - path: hpa.yaml
