# Augmentation: rewrites the description from the facts (template, or an LLM
# behind an OpenAI-compatible API when PGG_LLM_URL is set in pgg-config).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: augmentation
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: augmentation
spec:
  replicas: 1
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: augmentation
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pgg
        app.kubernetes.io/component: augmentation
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8083"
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
        - name: augmentation
          image: pgg:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["uvicorn", "services.augmentation.app:create_app", "--factory",
                    "--host", "0.0.0.0", "--port", "8083"]
          ports:
            - name: http
              containerPort: 8083
          env:
            - name: PGG_SERVICE
              value: augmentation
            - name: PGG_PORT
              value: "8083"
            - name: PGG_LLM_URL
              valueFrom:
                configMapKeyRef:
                  name: pgg-config
                  key: PGG_LLM_URL
                  optional: true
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
  name: augmentation
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: augmentation
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: augmentation
  ports:
    - name: http
      port: 8083
      targetPort: http
      appProtocol: http
