# Keep one gateway and one grounding replica through node drains.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: gateway
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: gateway
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: gateway
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: grounding
  labels:
    app.kubernetes.io/name: pgg
    app.kubernetes.io/component: grounding
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: pgg
      app.kubernetes.io/component: grounding
