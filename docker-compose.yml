# The pgg stack: one `docker compose up` (builds the image on first use) starts
# the gateway (REST :8080, gRPC :50051), the three stage services and Redis
# (AOF on). Optional profiles:
#   docker compose --profile llm up          # + Ollama (see deploy/compose/llm.yml
#                                            #   to point augmentation at it)
#   docker compose --profile monitoring up   # + Prometheus on :9090
# Variants: deploy/compose/*.yml (own map, LLM), used as extra -f files.
#
# Host-side variables (all optional): PGG_IMAGE, PGG_HTTP_HOST_PORT,
# PGG_GRPC_HOST_PORT, PGG_REDIS_URL (an external Redis instead of the bundled
# one), PGG_PROMETHEUS_HOST_PORT, PGG_LLM_MODEL.
# Scaling the stateless stages: `docker compose up --scale grounding=3`
# (compose's DNS round-robins the service name). To scale the gateway, drop
# its fixed host ports or put a proxy in front.

name: pgg

x-pgg: &pgg
  image: ${PGG_IMAGE:-pgg:local}
  build:
    context: .
    dockerfile: Dockerfile
  restart: unless-stopped
  read_only: true
  tmpfs:
    - /tmp
  cap_drop:
    - ALL
  security_opt:
    - no-new-privileges:true
  stop_grace_period: 20s
  deploy:
    resources:
      limits:
        cpus: "2"
        memory: 1g

x-healthcheck: &healthcheck
  interval: 10s
  timeout: 3s
  retries: 3
  start_period: 30s

services:
  gateway:
    <<: *pgg
    command: ["uvicorn", "services.gateway.app:create_app", "--factory",
              "--host", "0.0.0.0", "--port", "8080"]
    environment:
      PGG_SERVICE: gateway
      PGG_PORT: "8080"
      PGG_GRPC_PORT: "50051"
      PGG_REDIS_URL: ${PGG_REDIS_URL:-redis://redis:6379/0}
      PGG_GROUNDING_URL: http://grounding:8081
      PGG_PERCEPTION_URL: http://perception:8082
      PGG_AUGMENTATION_URL: http://augmentation:8083
      # Passed through only when set on the host; unset = the bundled map.
      PGG_MAP:
      # Browser origins allowed to call the API (e.g. an ops dashboard); unset = none.
      PGG_CORS_ORIGINS:
    ports:
      - "${PGG_HTTP_HOST_PORT:-8080}:8080"
      - "${PGG_GRPC_HOST_PORT:-50051}:50051"
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/healthz', timeout=2)"]
    depends_on:
      redis:
        condition: service_healthy
      grounding:
        condition: service_healthy
      perception:
        condition: service_healthy
      augmentation:
        condition: service_healthy

  grounding:
    <<: *pgg
    command: ["uvicorn", "services.grounding.app:create_app", "--factory",
              "--host", "0.0.0.0", "--port", "8081"]
    environment:
      PGG_SERVICE: grounding
      PGG_PORT: "8081"
      PGG_MAP:
      # OSM name languages the facts prefer (e.g. "en" or "en,de"); unset = the local name.
      PGG_NAME_LANGUAGES:
      # the fleet's map registry: a map PUT through the gateway reaches every replica
      PGG_REDIS_URL: ${PGG_REDIS_URL:-redis://redis:6379/0}
    expose:
      - "8081"
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8081/healthz', timeout=2)"]

  perception:
    <<: *pgg
    command: ["uvicorn", "services.perception.app:create_app", "--factory",
              "--host", "0.0.0.0", "--port", "8082"]
    environment:
      PGG_SERVICE: perception
      PGG_PORT: "8082"
    expose:
      - "8082"
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8082/healthz', timeout=2)"]

  augmentation:
    <<: *pgg
    command: ["uvicorn", "services.augmentation.app:create_app", "--factory",
              "--host", "0.0.0.0", "--port", "8083"]
    environment:
      PGG_SERVICE: augmentation
      PGG_PORT: "8083"
      # Unset = the deterministic template rewrite; deploy/compose/llm.yml
      # sets it to the Ollama service.
      PGG_LLM_URL:
      PGG_LLM_MODEL:
    expose:
      - "8083"
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8083/healthz', timeout=2)"]

  redis:
    image: redis:7.4-alpine
    command: ["redis-server", "/usr/local/etc/redis/redis.conf"]
    restart: unless-stopped
    # Not published on the host: only the gateway talks to Redis.
    expose:
      - "6379"
    volumes:
      - ./deploy/redis/redis.conf:/usr/local/etc/redis/redis.conf:ro
      - redis-data:/data
    healthcheck:
      test: ["CMD-SHELL", "redis-cli ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 10s

  ollama:
    image: ollama/ollama:${PGG_OLLAMA_TAG:-latest}
    profiles: ["llm"]
    restart: unless-stopped
    volumes:
      - ollama-models:/root/.ollama
    expose:
      - "11434"
    healthcheck:
      test: ["CMD", "ollama", "list"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  # One-shot: pulls the model into the ollama-models volume, then exits.
  ollama-pull:
    image: ollama/ollama:${PGG_OLLAMA_TAG:-latest}
    profiles: ["llm"]
    entrypoint: ["ollama"]
    command: ["pull", "${PGG_LLM_MODEL:-qwen2.5:1.5b-instruct}"]
    environment:
      OLLAMA_HOST: http://ollama:11434
    restart: "no"
    depends_on:
      ollama:
        condition: service_healthy

  prometheus:
    image: prom/prometheus:v2.55.1
    profiles: ["monitoring"]
    restart: unless-stopped
    command: ["--config.file=/etc/prometheus/prometheus.yml",
              "--storage.tsdb.path=/prometheus"]
    volumes:
      - ./deploy/prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "${PGG_PROMETHEUS_HOST_PORT:-9090}:9090"
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "-", "http://127.0.0.1:9090/-/healthy"]
      interval: 10s
      timeout: 3s
      retries: 5
    depends_on:
      gateway:
        condition: service_healthy

volumes:
  redis-data:
  ollama-models:
  prometheus-data:
