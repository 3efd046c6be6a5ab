# Gateway: the public REST (8080) and gRPC (50051) API. Stateless (state is in
# Redis), so it scales by replicas; hpa.yaml owns the replica count.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: gateway
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: gateway
spec:
  # No `replicas`: the HorizontalPodAutoscaler sets it (re-applying would reset it).
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: gateway
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pgg
        app.kubernetes.io/component: gateway
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: gateway
          image: pgg:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["uvicorn", "services.gateway.app:create_app", "--factory",
                    "--host", "0.0.0.0", "--port", "8080"]
          ports:
            - name: http
              containerPort: 8080
            - name: grpc
              containerPort: 50051
          envFrom:
            - configMapRef:
                name: pgg-config
          env:
            - name: PGG_SERVICE
              value: gateway
            - name: PGG_PORT
              value: "8080"
          # Generous start-up window: the map is loaded and indexed before /healthz answers.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 60
          # /readyz checks Redis and the stage services: a gateway that cannot
          # reach them leaves the Service instead of answering 503s.
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 3
          # Liveness must not depend on Redis, or a Redis outage restarts every gateway.
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          lifecycle:
            preStop:
              exec:
                # Let the endpoint removal propagate before uvicorn stops accepting.
                command: ["sleep", "5"]
          resources:
            requests:
              cpu: 500m
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: map
              mountPath: /maps
              readOnly: true
      volumes:
        - name: tmp
          emptyDir:
            medium: Memory
            sizeLimit: 64Mi
        - name: map
          configMap:
            name: pgg-map
            optional: true
---
# ClusterIP: robots on the LAN reach it through an Ingress / Gateway API route,
# or change `type` to LoadBalancer (or NodePort). gRPC streams are long-lived
# HTTP/2 connections, balanced per connection: each robot's stream sticks to
# one replica, which is fine because no replica holds state.
apiVersion: v1
kind: Service
metadata:
  name: gateway
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: gateway
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: gateway
  ports:
    - name: http
      port: 8080
      targetPort: http
      appProtocol: http
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
