# Only the gateway is reachable from outside the namespace's pgg pods: Redis
# (no password in-cluster) accepts the gateway and the grounding replicas (which
# read the fleet's map from it), the stage services the gateway alone.
# Kubelet probes are not subject to these policies.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: redis-from-gateway
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: redis
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: redis
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: pgg
              app.kubernetes.io/component: gateway
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: pgg
              app.kubernetes.io/component: grounding
      ports:
        - protocol: TCP
          port: 6379
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: grounding-from-gateway
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: grounding
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: grounding
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: pgg
              app.kubernetes.io/component: gateway
      ports:
        - protocol: TCP
          port: 8081
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: perception-from-gateway
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: perception
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: perception
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: pgg
              app.kubernetes.io/component: gateway
      ports:
        - protocol: TCP
          port: 8082
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: augmentation-from-gateway
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: augmentation
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: augmentation
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: pgg
              app.kubernetes.io/component: gateway
      ports:
        - protocol: TCP
          port: 8083
