# Controller replicas. Game clients (and load tests) reach every ready replica through the
# headless Service `controller` (dns:///controller:50052 with round_robin: one Drive stream
# per call, each on a ready pod). On SIGTERM a controller reports NOT_SERVING at once, ends
# its streams with OK and exits in seconds, well inside the grace period; clients open the
# stream again and land on another replica.
apiVersion: v1
kind: Service
metadata:
  name: controller
  labels:
    app.kubernetes.io/name: racon-controller
    app.kubernetes.io/component: controller
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: racon-controller
  ports:
    - name: grpc
      port: 50052
      targetPort: grpc
    - name: metrics
      port: 9102
      targetPort: metrics
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: controller
  labels:
    app.kubernetes.io/name: racon-controller
    app.kubernetes.io/component: controller
spec:
  replicas: 2
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: racon-controller
  template:
    metadata:
      labels:
        app.kubernetes.io/name: racon-controller
        app.kubernetes.io/component: controller
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9102"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: controller
          image: racon-controller
          imagePullPolicy: IfNotPresent
          args: ["racon", "controller", "serve"]
          env:
            - name: RACON_CONTROLLER_HOST
              value: 0.0.0.0
            - name: RACON_CONTROLLER_PORT
              value: "50052"
            - name: RACON_CONTROLLER_METRICS_PORT
              value: "9102"
            - name: RACON_CONTROLLER_RETRIEVER_ADDRESS
              value: dns:///retriever:50051
            - name: RACON_CONTROLLER_DATABASES
              value: locomotion,cartwheel_landed,cartwheel,zombie
            - name: RACON_CONTROLLER_SLOTS
              value: "128"
            - name: RACON_CONTROLLER_THREADS
              value: "2"
            - name: RACON_CONTROLLER_TORCH_THREADS
              value: "1"
            # The shipped trained policy, copied into the image from models/racon/ (kinematic,
            # and every frame says so, while that file is absent). To serve what the trainer
            # writes instead: /var/lib/racon/runs/racon/last.safetensors (the volume below).
            - name: RACON_CONTROLLER_CHECKPOINT
              value: /opt/racon-models/racon/last.safetensors
            - name: RACON_CONTROLLER_CHECKPOINT_POLL_S
              value: "5"
            # The retrievers' store (the same Redis URL and prefix as deploy/k8s/retriever.yaml):
            # a database POSTed to any retriever joins the running controllers, no restart.
            - name: RACON_CONTROLLER_REDIS_URL
              value: redis://redis:6379/0
            - name: RACON_CONTROLLER_REDIS_PREFIX
              value: "racon:"
            # Set to the trainer's run name (`racon`, the name of the config in trainer.yaml)
            # to hot-swap the policy versions it publishes to Redis; empty: none.
            - name: RACON_CONTROLLER_POLICY_RUN
              value: ""
            - name: RACON_CONTROLLER_LOG_LEVEL
              value: INFO
          ports:
            - name: grpc
              containerPort: 50052
            - name: metrics
              containerPort: 9102
          startupProbe:
            grpc:
              port: 50052
              service: racon.v1.ControllerService
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50052
              service: racon.v1.ControllerService
            periodSeconds: 2
            timeoutSeconds: 2
          livenessProbe:
            grpc:
              port: 50052
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 6
          # No CPU limit: CFS throttling stalls the 30 Hz clock; the request reserves cores.
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: checkpoints
              mountPath: /var/lib/racon/runs
              readOnly: true
      volumes:
        - name: checkpoints
          persistentVolumeClaim:
            claimName: racon-checkpoints
            readOnly: true
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: controller
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: racon-controller
