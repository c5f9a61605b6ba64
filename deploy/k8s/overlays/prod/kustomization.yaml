# Production: a pinned image from the registry, at least three replicas spread over zones.
# Replace the image name with your registry's, and the tag with the release you build.
#   kubectl apply -k deploy/k8s/overlays/prod
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: offdyn
resources:
  - namespace.yaml
  - ../../base
images:
  - name: offdyn
    newName: ghcr.io/offdyn/offdyn
    newTag: 0.1.0
patches:
  - path: deployment.yaml
  - path: hpa.yaml
