# Redis for the pgg state store: one node, AOF on, data on a PersistentVolume.
#
# External Redis instead (a managed service, Redis Cluster when one node is not
# enough; pgg's keys carry a {robot:recording} hash tag so one recording's keys
# share a slot): remove this file from kustomization.yaml and set the gateway's
# PGG_REDIS_URL (configmap.yaml, or a Secret when the URL holds a password),
# e.g. rediss://:PASSWORD@redis.example.internal:6380/0.
apiVersion: v1
kind: ConfigMap
metadata:
  name: redis-config
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: redis
data:
  # Verbatim copy of deploy/redis/redis.conf (tests/unit/deploy keeps them equal).
  redis.conf: |
    # Redis for the pgg state store (track beliefs, Kalman states, window results).
    # Used by docker-compose.yml (mounted at /usr/local/etc/redis/redis.conf) and
    # copied verbatim into deploy/k8s/redis.yaml (a test keeps the two equal).
    #
    # Durability: AOF on, fsync every second. A crash loses at most ~1 s of
    # applied windows; robots retry those and the exactly-once commit (window_id)
    # makes the retry safe. RDB snapshots are off: the AOF (with an RDB preamble
    # on rewrite) is the only persistence.

    bind 0.0.0.0
    protected-mode no
    port 6379
    dir /data

    appendonly yes
    appendfilename "appendonly.aof"
    appendfsync everysec
    aof-use-rdb-preamble yes
    auto-aof-rewrite-percentage 100
    auto-aof-rewrite-min-size 64mb
    save ""

    # State must never be evicted silently: a full Redis makes commits fail
    # (the gateway answers 503) instead of dropping a recording's tracks.
    maxmemory-policy noeviction

    # Idle client connections are closed by the gateway's pool, not by Redis.
    timeout 0
    tcp-keepalive 60
---
# Headless: a stable DNS name per pod (redis-0.redis) for the StatefulSet; the
# gateway connects to redis:6379 (the only pod).
apiVersion: v1
kind: Service
metadata:
  name: redis
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: redis
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: redis
  ports:
    - name: redis
      port: 6379
      targetPort: redis
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: redis
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: redis
spec:
  serviceName: redis
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: redis
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pgg
        app.kubernetes.io/component: redis
    spec:
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
        runAsGroup: 999
        fsGroup: 999
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: redis
          image: redis:7.4-alpine
          imagePullPolicy: IfNotPresent
          # maxmemory below the container limit: a full Redis rejects writes
          # (noeviction -> the gateway answers 503) instead of being OOM-killed.
          command: ["redis-server", "/usr/local/etc/redis/redis.conf", "--maxmemory", "1536mb"]
          ports:
            - name: redis
              containerPort: 6379
          # Replaying a large AOF takes a while; ping answers LOADING until done.
          startupProbe:
            tcpSocket:
              port: redis
            periodSeconds: 2
            failureThreshold: 150
          readinessProbe:
            exec:
              command: ["sh", "-c", "redis-cli ping | grep -q PONG"]
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 3
          livenessProbe:
            tcpSocket:
              port: redis
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 6
          resources:
            requests:
              cpu: 250m
              memory: 512Mi
            limits:
              cpu: "1"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: config
              mountPath: /usr/local/etc/redis
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: redis-config
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: pgg
          app.kubernetes.io/component: redis
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 5Gi
