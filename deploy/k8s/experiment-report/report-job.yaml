# `offdyn report --runs-dir /runs` over the shared volume: it writes docs/results.md (and its
# plots) below the working directory /runs. On success the pod's log is results.md alone (the
# report's own log lines are shown only when it fails), so `kubectl logs` fetches the report.
apiVersion: batch/v1
kind: Job
metadata:
  name: offdyn-report
  labels:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: report
spec:
  completions: 1
  parallelism: 1
  backoffLimit: 2
  template:
    metadata:
      labels:
        app.kubernetes.io/name: offdyn
        app.kubernetes.io/component: report
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: report
          image: offdyn:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["/bin/sh", "-c"]
          args:
            - >-
              log="$(/opt/offdyn/bin/offdyn report --runs-dir /runs 2>&1)"
              || { printf '%s\n' "$log" >&2; exit 1; };
              cat /runs/docs/results.md
          workingDir: /runs
          resources:
            requests:
              cpu: 500m
              memory: 512Mi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: runs
              mountPath: /runs
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: offdyn-runs
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
