# Grounding: association filter + Kalman over the loaded OSM map. Stateless (the
# gateway sends each window with its tracks' encoded state), so it scales by
# replicas; hpa.yaml owns the replica count. Every replica loads the map.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: grounding
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: grounding
spec:
  # No `replicas`: the HorizontalPodAutoscaler sets it (re-applying would reset it).
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: grounding
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pgg
        app.kubernetes.io/component: grounding
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8081"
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
        - name: grounding
          image: pgg:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["uvicorn", "services.grounding.app:create_app", "--factory",
                    "--host", "0.0.0.0", "--port", "8081"]
          ports:
            - name: http
              containerPort: 8081
          env:
            - name: PGG_SERVICE
              value: grounding
            - name: PGG_PORT
              value: "8081"
            - name: PGG_MAP
              valueFrom:
                configMapKeyRef:
                  name: pgg-config
                  key: PGG_MAP
                  optional: true
            # OSM name languages the facts prefer (e.g. "en" or "en,de"); unset:
            # the local name. The same on every replica.
            - name: PGG_NAME_LANGUAGES
              valueFrom:
                configMapKeyRef:
                  name: pgg-config
                  key: PGG_NAME_LANGUAGES
                  optional: true
            # The fleet's map registry: a map PUT through a gateway reaches every
            # replica, the ones the HPA starts later included.
            - name: PGG_REDIS_URL
              valueFrom:
                configMapKeyRef:
                  name: pgg-config
                  key: PGG_REDIS_URL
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
apiVersion: v1
kind: Service
metadata:
  name: grounding
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: grounding
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: grounding
  ports:
    - name: http
      port: 8081
      targetPort: http
      appProtocol: http
