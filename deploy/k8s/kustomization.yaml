# kubectl apply -k deploy/k8s
# Image: build and push the repository's Dockerfile, then set it here, e.g.
#   kustomize edit set image pgg=registry.example.com/pgg:0.1.0
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: pgg
labels:
  - pairs:
      app.kubernetes.io/part-of: pgg
resources:
  - namespace.yaml
  - configmap.yaml
  - redis.yaml
  - gateway.yaml
  - grounding.yaml
  - perception.yaml
  - augmentation.yaml
  - hpa.yaml
  - pdb.yaml
  - networkpolicy.yaml
images:
  - name: pgg
    newTag: 0.1.0
