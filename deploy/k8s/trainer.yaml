# Training: the trainer is a Job (one learner; it resumes from its last checkpoint when its
# pod is restarted) and the rollout workers a Deployment that scales freely across nodes:
#   kubectl -n racon scale deployment/worker --replicas=16
# Workers connect to the Service `trainer`, register, collect rollouts with the policy
# version they are given and upload them; the trainer updates once enough have arrived.
# When the Job completes, scale the workers to 0 (docs/deploy.md).
apiVersion: v1
kind: Service
metadata:
  name: trainer
  labels:
    app.kubernetes.io/name: racon-trainer
    app.kubernetes.io/component: trainer
spec:
  selector:
    app.kubernetes.io/name: racon-trainer
  ports:
    - name: grpc
      port: 50061
      targetPort: grpc
    - name: metrics
      port: 9103
      targetPort: metrics
---
apiVersion: batch/v1
kind: Job
metadata:
  name: trainer
  labels:
    app.kubernetes.io/name: racon-trainer
    app.kubernetes.io/component: trainer
spec:
  backoffLimit: 10
  template:
    metadata:
      labels:
        app.kubernetes.io/name: racon-trainer
        app.kubernetes.io/component: trainer
    spec:
      restartPolicy: OnFailure
      # SIGTERM lets the update in progress finish and writes a checkpoint first.
      terminationGracePeriodSeconds: 120
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: trainer
          image: racon-trainer
          imagePullPolicy: IfNotPresent
          args: ["racon", "trainer", "serve", "/opt/racon-data/configs/train/racon.yaml"]
          env:
            - name: RACON_TRAINER_HOST
              value: 0.0.0.0
            - name: RACON_TRAINER_PORT
              value: "50061"
            - name: RACON_TRAINER_RUN_DIR
              value: /var/lib/racon/runs/racon
            - name: RACON_TRAINER_RESUME
              value: "true"
            - name: RACON_TRAINER_REDIS_URL
              value: redis://redis:6379/0
            - name: RACON_TRAINER_METRICS_PORT
              value: "9103"
            - name: RACON_TRAINER_MAX_WORKERS
              value: "64"
            - name: RACON_TRAINER_LOG_LEVEL
              value: INFO
          ports:
            - name: grpc
              containerPort: 50061
            - name: metrics
              containerPort: 9103
          startupProbe:
            grpc:
              port: 50061
              service: racon.v1.TrainerService
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50061
              service: racon.v1.TrainerService
            periodSeconds: 5
            timeoutSeconds: 3
          livenessProbe:
            grpc:
              port: 50061
            periodSeconds: 30
            timeoutSeconds: 10
            failureThreshold: 10
          resources:
            requests:
              cpu: "4"
              memory: 8Gi
            limits:
              memory: 16Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: checkpoints
              mountPath: /var/lib/racon/runs
      volumes:
        - name: checkpoints
          persistentVolumeClaim:
            claimName: racon-checkpoints
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: worker
  labels:
    app.kubernetes.io/name: racon-worker
    app.kubernetes.io/component: worker
spec:
  replicas: 4
  selector:
    matchLabels:
      app.kubernetes.io/name: racon-worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: racon-worker
        app.kubernetes.io/component: worker
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: worker
          image: racon-trainer
          imagePullPolicy: IfNotPresent
          args: ["racon", "trainer", "worker"]
          env:
            - name: RACON_WORKER_TRAINER
              value: trainer:50061
            - name: RACON_WORKER_TORCH_THREADS
              value: "1"
            - name: RACON_WORKER_CONNECT_TIMEOUT_S
              value: "300"
            - name: RACON_WORKER_LOG_LEVEL
              value: INFO
          # Alive while the trainer lists a worker of this pod (its name is host:pid).
          livenessProbe:
            exec:
              command: ["python", "-m", "racon.cli_deploy", "health", "trainer:50061", "--worker"]
            initialDelaySeconds: 300
            periodSeconds: 60
            timeoutSeconds: 10
            failureThreshold: 5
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
