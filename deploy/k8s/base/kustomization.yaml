# The planning service: Deployment, headless gRPC Service (client-side load balancing), metrics
# Service, model config, autoscaler and disruption budget. Apply an overlay, not this base:
#   kubectl apply -k deploy/k8s/overlays/dev
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization

labels:
  - pairs:
      app.kubernetes.io/part-of: offdyn
    includeSelectors: false
    includeTemplates: true

resources:
  - serviceaccount.yaml
  - deployment.yaml
  - service-grpc.yaml
  - service-metrics.yaml
  - hpa.yaml
  - pdb.yaml

# The server's model config (--config). The generated name carries a hash of the content, so a
# changed config rolls the Deployment.
configMapGenerator:
  - name: offdyn-models
    files:
      - models.json
