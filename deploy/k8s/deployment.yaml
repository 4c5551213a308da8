# walkgen-server replicas. Sizing: each replica runs its denoising passes on
# WALKGEN_THREADS intra-op threads, so requests = limits = that many CPUs (Guaranteed-style
# CPU, no throttling surprises); see deploy/README.md "Sizing" for walks/s per core.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: walkgen
  labels:
    app.kubernetes.io/name: walkgen
    app.kubernetes.io/component: server
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: walkgen
      app.kubernetes.io/component: server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: walkgen
        app.kubernetes.io/component: server
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      # preStop sleep (5 s) + server drain (--grace_s 10 s) + margin. Must stay larger than
      # their sum or the kubelet SIGKILLs streams that are still finishing.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: walkgen
              app.kubernetes.io/component: server
      containers:
        - name: walkgen
          image: walkgen:latest   # push to your registry and pin a digest
          imagePullPolicy: IfNotPresent
          ports:
            - {name: grpc, containerPort: 50051, protocol: TCP}
            - {name: metrics, containerPort: 9090, protocol: TCP}
          env:
            - {name: WALKGEN_LISTEN, value: "0.0.0.0:50051"}
            - {name: WALKGEN_METRICS_PORT, value: "9090"}
            - {name: WALKGEN_THREADS, value: "2"}       # = the CPU request/limit below
            - {name: WALKGEN_MAX_BATCH, value: "16"}
            - {name: WALKGEN_MAX_QUEUE, value: "256"}
            - {name: WALKGEN_MAX_WAIT_MS, value: "0"}
            - {name: WALKGEN_GRACE_S, value: "10"}
            - {name: WALKGEN_LOG_LEVEL, value: "info"}
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {cpu: "2", memory: 3Gi}
          # Model loading + warm-up: up to 2 minutes before liveness starts counting.
          startupProbe:
            grpc: {port: 50051, service: walkgen.v1.WalkGen}
            periodSeconds: 2
            failureThreshold: 60
          # Not SERVING (warming up, or draining after SIGTERM): out of the endpoints.
          readinessProbe:
            grpc: {port: 50051, service: walkgen.v1.WalkGen}
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          # The process answers the health service at all; a busy server still answers
          # (health runs outside the batch queue), so a generous threshold.
          livenessProbe:
            grpc: {port: 50051}
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          lifecycle:
            preStop:
              # Keep serving while the endpoint removal reaches every proxy and client
              # resolver; only then does SIGTERM start the server's drain.
              exec: {command: ["sleep", "5"]}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp
          emptyDir: {sizeLimit: 256Mi}
