# The report over the grid's run directories, once the experiment Job has completed:
#   kubectl -n offdyn-experiments wait --for=condition=complete --timeout=-1s job/offdyn-experiment
#   kubectl apply -k deploy/k8s/experiment-report
#   kubectl -n offdyn-experiments wait --for=condition=complete job/offdyn-report
#   kubectl -n offdyn-experiments logs job/offdyn-report > docs/results.md
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: offdyn-experiments
labels:
  - pairs:
      app.kubernetes.io/part-of: offdyn
    includeSelectors: false
    includeTemplates: true
resources:
  - report-job.yaml
