# Perception: detection / depth / re-ID for frames the robot sent without them.
# Stateless; scale with `kubectl scale` or add an HPA like hpa.yaml's.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: perception
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: perception
spec:
  replicas: 1
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: perception
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pgg
        app.kubernetes.io/component: perception
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8082"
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
        - name: perception
          image: pgg:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["uvicorn", "services.perception.app:create_app", "--factory",
                    "--host", "0.0.0.0", "--port", "8082"]
          ports:
            - name: http
              containerPort: 8082
          env:
            - name: PGG_SERVICE
              value: perception
            - name: PGG_PORT
              value: "8082"
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 3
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
      volumes:
        - name: tmp
          emptyDir:
            medium: Memory
            sizeLimit: 64Mi
---
apiVersion: v1
kind: Service
metadata:
  name: perception
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: perception
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: perception
  ports:
    - name: http
      port: 8082
      targetPort: http
      appProtocol: http
