# Three walkgen-server replicas behind nginx as the gRPC load balancer:
#   docker compose -f deploy/compose.yaml up --build      (or: podman-compose ...)
#   walkgen --server 127.0.0.1:50051 catalog
# Tuning from the shell: WALKGEN_MAX_BATCH, WALKGEN_MAX_QUEUE, WALKGEN_MAX_WAIT_MS,
# WALKGEN_THREADS (intra-op threads, keep equal to the CPUs per replica), WALKGEN_PORT
# (the published gRPC port).

x-walkgen: &walkgen
  image: walkgen:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  environment:
    WALKGEN_MAX_BATCH: ${WALKGEN_MAX_BATCH:-16}
    WALKGEN_MAX_QUEUE: ${WALKGEN_MAX_QUEUE:-256}
    WALKGEN_MAX_WAIT_MS: ${WALKGEN_MAX_WAIT_MS:-0}
    WALKGEN_THREADS: ${WALKGEN_THREADS:-2}
    WALKGEN_GRACE_S: "10"
    WALKGEN_LOG_LEVEL: ${WALKGEN_LOG_LEVEL:-info}
  expose: ["50051", "9090"]
  cpus: 2
  mem_limit: 3g
  # Longer than the server's drain (WALKGEN_GRACE_S) so in-flight streams finish.
  stop_grace_period: 20s
  restart: unless-stopped
  # The image's HEALTHCHECK (grpc.health.v1 through the bundled CLI) applies.

services:
  walkgen-1:
    <<: *walkgen
    ports: ["127.0.0.1:9091:9090"]   # Prometheus metrics of this replica
  walkgen-2:
    <<: *walkgen
    ports: ["127.0.0.1:9092:9090"]
  walkgen-3:
    <<: *walkgen
    ports: ["127.0.0.1:9093:9090"]

  lb:
    build:
      context: .
      dockerfile: nginx.Dockerfile
    image: walkgen-lb:latest
    environment:
      # nginx resolves these once at start; depends_on below makes them exist by then.
      WALKGEN_UPSTREAM_HOSTS: walkgen-1:50051,walkgen-2:50051,walkgen-3:50051
    ports: ["${WALKGEN_PORT:-50051}:50051"]
    depends_on:
      walkgen-1: {condition: service_healthy}
      walkgen-2: {condition: service_healthy}
      walkgen-3: {condition: service_healthy}
    stop_grace_period: 20s
    restart: unless-stopped
