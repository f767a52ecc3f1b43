# The web viewer and its WebSocket gateway (`racon view`). Each open page holds one Drive
# stream on a controller, reached through the headless Service `controller` (the gateway's
# channel keeps to one ready controller and moves to another when that one goes). Open it
# with `kubectl -n racon port-forward service/viewer 8090:8090` and http://127.0.0.1:8090/,
# or put an ingress that passes WebSockets in front of the Service `viewer`.
apiVersion: v1
kind: Service
metadata:
  name: viewer
  labels:
    app.kubernetes.io/name: racon-viewer
    app.kubernetes.io/component: viewer
spec:
  selector:
    app.kubernetes.io/name: racon-viewer
  ports:
    - name: http
      port: 8090
      targetPort: http
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: viewer
  labels:
    app.kubernetes.io/name: racon-viewer
    app.kubernetes.io/component: viewer
spec:
  replicas: 1
  # A new pod is ready before the old one goes, so the page always finds a gateway.
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: racon-viewer
  template:
    metadata:
      labels:
        app.kubernetes.io/name: racon-viewer
        app.kubernetes.io/component: viewer
    spec:
      # SIGTERM: the gateway stops listening, closes its WebSockets (the page reconnects, to
      # a ready pod) and ends their Drive streams, waiting at most 10 s for them.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: viewer
          image: racon-viewer
          imagePullPolicy: IfNotPresent
          args: ["racon", "view"]
          env:
            - name: RACON_GATEWAY_HOST
              value: 0.0.0.0
            - name: RACON_GATEWAY_PORT
              value: "8090"
            - name: RACON_GATEWAY_CONTROLLER_ADDRESS
              value: controller:50052
            - name: RACON_GATEWAY_RETRIEVER_URL
              value: http://retriever-rest:8080
            - name: RACON_GATEWAY_LOG_LEVEL
              value: INFO
          ports:
            - name: http
              containerPort: 8090
          # GET /healthz answers once the gateway listens, whether or not a controller is
          # ready: the page says when it is not, and its WebSocket retries.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 30
          readinessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 6
          # No CPU limit: throttling would bunch the 30 Hz frames it relays.
          resources:
            requests:
              cpu: 250m
              memory: 512Mi
            limits:
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
