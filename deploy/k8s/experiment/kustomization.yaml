# The experiment grid (setting x method x seed) as one Indexed Job: index i runs the grid's i-th
# run and writes its run directory to the shared volume offdyn-runs. Before applying, create
# the grid ConfigMap (docs/deploy.md, "Experiment grid"):
#   kubectl apply -f deploy/k8s/experiment/namespace.yaml
#   kubectl -n offdyn-experiments create configmap offdyn-grid --from-file=grid.json=<grid.json>
#   kubectl apply -k deploy/k8s/experiment
# When every index has completed, build the report with deploy/k8s/experiment-report.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: offdyn-experiments
labels:
  - pairs:
      app.kubernetes.io/part-of: offdyn
    includeSelectors: false
    includeTemplates: true
resources:
  - namespace.yaml
  - runs-pvc.yaml
  - experiment-job.yaml
