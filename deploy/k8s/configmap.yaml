# Settings shared by the pgg services (pydantic-settings, PGG_ prefix).
# The gateway reads all of them (envFrom); the stages pick single keys.
#
# Your own OSM extract (default: the map bundled in the image):
#   kubectl -n pgg create configmap pgg-map --from-file=map.osm.gz=./my-campus.osm.gz
# then uncomment PGG_MAP below and `kubectl apply -k deploy/k8s` again (and
# `kubectl -n pgg rollout restart deploy/gateway deploy/grounding`). The gateway
# and grounding pods mount that ConfigMap (optional) at /maps. A ConfigMap holds
# at most 1 MiB; for a larger extract mount a volume (PVC or an init container
# that downloads it) at /maps instead, or upload it with PUT /v1/maps.
#
# External Redis (managed service, Redis Cluster): point PGG_REDIS_URL at it
# (rediss:// for TLS; credentials belong in a Secret, e.g. a `pgg-redis` Secret
# with key PGG_REDIS_URL added to the gateway's envFrom) and drop redis.yaml
# from kustomization.yaml.
apiVersion: v1
kind: ConfigMap
metadata:
  name: pgg-config
  labels:
    app.kubernetes.io/name: pgg
data:
  PGG_REDIS_URL: redis://redis:6379/0
  PGG_GROUNDING_URL: http://grounding:8081
  PGG_PERCEPTION_URL: http://perception:8082
  PGG_AUGMENTATION_URL: http://augmentation:8083
  PGG_GRPC_PORT: "50051"
  # PGG_MAP: /maps/map.osm.gz
  # PGG_NAME_LANGUAGES: en                    # name:<code> names preferred (grounding)
  # PGG_LLM_URL: http://ollama:11434/v1      # an OpenAI-compatible server for augmentation
