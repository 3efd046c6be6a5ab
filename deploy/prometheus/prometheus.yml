# Prometheus scrape config for the pgg stack (docker compose --profile monitoring).
# DNS service discovery on the compose service names finds every replica
# (`docker compose up --scale grounding=3`), not only the first. Every pgg
# service serves GET /metrics; the gateway's carries the request latency
# histograms, window counters, errors and Redis latency.
global:
  scrape_interval: 15s
  evaluation_interval: 15s

scrape_configs:
  - job_name: pgg-gateway
    metrics_path: /metrics
    dns_sd_configs:
      - names: [gateway]
        type: A
        port: 8080
  - job_name: pgg-grounding
    metrics_path: /metrics
    dns_sd_configs:
      - names: [grounding]
        type: A
        port: 8081
  - job_name: pgg-perception
    metrics_path: /metrics
    dns_sd_configs:
      - names: [perception]
        type: A
        port: 8082
  - job_name: pgg-augmentation
    metrics_path: /metrics
    dns_sd_configs:
      - names: [augmentation]
        type: A
        port: 8083
  - job_name: prometheus
    static_configs:
      - targets: ["localhost:9090"]
