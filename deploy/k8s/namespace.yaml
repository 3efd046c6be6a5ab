apiVersion: v1
kind: Namespace
metadata:
  name: pgg
  labels:
    app.kubernetes.io/name: pgg
    # The pods run non-root with a read-only root filesystem and no capabilities.
    pod-security.kubernetes.io/enforce: restricted
