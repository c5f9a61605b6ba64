# The planning service. Sizing (docs/deploy.md, "Resources"): the model thread runs burn's CPU
# backend on 2 threads; docs/performance.md measures a 20-step plan of the paper's U-Net at
# 46.94 ms (p50, batch 1) on 2 threads of a 2-core machine, and batches of 32 use both cores.
# Hence a 2-CPU request and no CPU limit (CFS throttling would stretch every plan).
# No `replicas`: the HorizontalPodAutoscaler owns the count, and re-applying must not reset it.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: offdyn-planner
  labels:
    app.kubernetes.io/name: offdyn
    app.kubernetes.io/component: planner
spec:
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: offdyn
      app.kubernetes.io/component: planner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: offdyn
        app.kubernetes.io/component: planner
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      serviceAccountName: offdyn-planner
      automountServiceAccountToken: false
      # preStop pause (5 s) + drain of in-flight plans (--shutdown-grace-s, 20 s) + margin. A full
      # batch takes a few seconds at most (see above).
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: offdyn
              app.kubernetes.io/component: planner
      containers:
        - name: planner
          image: offdyn:0.1.0
          imagePullPolicy: IfNotPresent
          args:
            - --listen=0.0.0.0:50051
            - --metrics-listen=0.0.0.0:9090
            - --config=/etc/offdyn/config/models.json
            - --log-format=json
            # Drain budget after SIGTERM; with the 5 s preStop pause it stays inside
            # terminationGracePeriodSeconds.
            - --shutdown-grace-s=20
          env:
            - name: OFFDYN_LOG
              value: info
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
          # The server listens only after loading and warming up every model, and reports
          # offdyn.planner.v1.Planner SERVING in grpc.health.v1 only then: the startup probe
          # allows 2 minutes for that before liveness takes over.
          startupProbe:
            grpc:
              port: 50051
              service: offdyn.planner.v1.Planner
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 60
          # Ready = the Planner service is SERVING (it turns NOT_SERVING while draining), which
          # takes the pod out of the headless Service's DNS answers.
          readinessProbe:
            grpc:
              port: 50051
              service: offdyn.planner.v1.Planner
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          # Alive = the server as a whole answers health checks (service ""), so a pod that is
          # draining or overloaded is not restarted for it.
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            # Give endpoint removal time to reach clients before SIGTERM starts the drain.
            preStop:
              exec:
                command: ["/bin/sleep", "5"]
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /etc/offdyn/config
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: offdyn-models
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
