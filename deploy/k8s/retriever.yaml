# Retriever replicas following one Redis registry. Controllers reach every ready replica
# through the headless Service `retriever` (dns:///retriever:50051, balanced per call);
# admins POST /databases to any replica through `retriever-rest`.
apiVersion: v1
kind: Service
metadata:
  name: retriever
  labels:
    app.kubernetes.io/name: racon-retriever
    app.kubernetes.io/component: retriever
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: racon-retriever
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
---
apiVersion: v1
kind: Service
metadata:
  name: retriever-rest
  labels:
    app.kubernetes.io/name: racon-retriever
    app.kubernetes.io/component: retriever
spec:
  selector:
    app.kubernetes.io/name: racon-retriever
  ports:
    - name: http
      port: 8080
      targetPort: http
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: retriever
  labels:
    app.kubernetes.io/name: racon-retriever
    app.kubernetes.io/component: retriever
spec:
  replicas: 2
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: racon-retriever
  template:
    metadata:
      labels:
        app.kubernetes.io/name: racon-retriever
        app.kubernetes.io/component: retriever
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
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
        - name: retriever
          image: racon-retriever
          imagePullPolicy: IfNotPresent
          args: ["racon", "retriever", "serve"]
          env:
            - name: RACON_RETRIEVER_HOST
              value: 0.0.0.0
            - name: RACON_RETRIEVER_GRPC_PORT
              value: "50051"
            - name: RACON_RETRIEVER_HTTP_PORT
              value: "8080"
            - name: RACON_RETRIEVER_REDIS_URL
              value: redis://redis:6379/0
            - name: RACON_RETRIEVER_REDIS_PREFIX
              value: "racon:"
            - name: RACON_RETRIEVER_PRELOAD
              value: locomotion,cartwheel_landed,cartwheel
            - name: RACON_RETRIEVER_LOG_LEVEL
              value: INFO
            - name: RACON_RETRIEVER_ADMIN_TOKEN
              valueFrom:
                secretKeyRef:
                  name: racon-admin
                  key: token
                  optional: true
          ports:
            - name: grpc
              containerPort: 50051
            - name: http
              containerPort: 8080
          # A large database takes its index build time before the first SERVING.
          startupProbe:
            grpc:
              port: 50051
              service: racon.v1.RetrieverService
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50051
              service: racon.v1.RetrieverService
            periodSeconds: 5
            timeoutSeconds: 2
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 6
          resources:
            requests:
              cpu: 500m
              memory: 1Gi
            limits:
              memory: 3Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: retriever
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: racon-retriever
