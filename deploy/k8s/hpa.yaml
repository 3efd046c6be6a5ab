# CPU-based autoscaling of the two hot stateless services. Requests in the
# Deployments (500m) are the 100 % mark; scale out above 70 % of them.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: gateway
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: gateway
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: gateway
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      # Robots hold gRPC streams; do not flap replicas (and their streams) away.
      stabilizationWindowSeconds: 300
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: grounding
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: grounding
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: grounding
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
