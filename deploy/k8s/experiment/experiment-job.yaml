# One pod per grid run: `offdyn experiment run-index --grid <grid.json> --index <i> --runs-dir
# /runs`, the same entry point that runs an index on a workstation. `completions` must equal the
# number of runs in the grid: 216 = Table 1's 9 settings x 8 methods x 3 seeds; change it (and
# `parallelism`, the number of pods at once) with a patch when the grid differs.
# A failed index is retried on its own (backoffLimitPerIndex, Kubernetes >= 1.29) and resumes
# from its run directory's last checkpoint, which sits on the shared volume.
apiVersion: batch/v1
kind: Job
metadata:
  name: offdyn-experiment
  labels:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: experiment
spec:
  completionMode: Indexed
  completions: 216
  parallelism: 8
  backoffLimitPerIndex: 2
  template:
    metadata:
      labels:
        app.kubernetes.io/name: offdyn
        app.kubernetes.io/component: experiment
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
        - name: run
          image: offdyn:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["/opt/offdyn/bin/offdyn"]
          args:
            - experiment
            - run-index
            - --grid
            - /etc/offdyn/grid/grid.json
            - --index
            - $(GRID_INDEX)
            - --runs-dir
            - /runs
          env:
            # The Job controller also sets JOB_COMPLETION_INDEX; naming the downward-API field
            # here keeps the argument's source explicit.
            - name: GRID_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
          # Relative paths (and MuJoCo's log file) land on the shared volume, never on the
          # read-only root file system.
          workingDir: /runs
          # Training uses burn's CPU backend on 2 threads (docs/performance.md's training figures
          # were measured so). Memory: two datasets and the models, an estimate, not measured.
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              memory: 8Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: runs
              mountPath: /runs
            - name: grid
              mountPath: /etc/offdyn/grid
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: offdyn-runs
        - name: grid
          configMap:
            name: offdyn-grid
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
