# A coordinator and N workers on one Docker host (from the repository root):
#   head -c 32 /dev/urandom | base64 > deploy/docker/token && chmod 600 deploy/docker/token
#   docker compose -f deploy/docker/compose.yaml up --build --scale worker=4
#   docker compose -f deploy/docker/compose.yaml exec coordinator \
#       shearfarm-coordinator status --addr http://127.0.0.1:50051 --token-file /run/secrets/token --watch
# The summary lands in the `shearfarm-state` volume (out/summary.md); copy it out with
#   docker compose -f deploy/docker/compose.yaml cp coordinator:/var/lib/shearfarm/out ./shearfarm-out
name: shearfarm

services:
  coordinator:
    build:
      context: ../..
      dockerfile: deploy/docker/Dockerfile
    image: shearfarm:0.1.0
    command:
      - shearfarm-coordinator
      - serve
      - --campaign
      - /etc/shearfarm/campaign.toml
      - --state
      - /var/lib/shearfarm/state
      - --out
      - /var/lib/shearfarm/out
      - --listen
      - 0.0.0.0:50051
      - --metrics-listen
      - 0.0.0.0:9090
      - --token-file
      - /run/secrets/token
    ports:
      - "127.0.0.1:50051:50051"
      - "127.0.0.1:9090:9090"
    volumes:
      - shearfarm-state:/var/lib/shearfarm
      - ./campaign.toml:/etc/shearfarm/campaign.toml:ro
    secrets:
      - token
    healthcheck:
      test: ["CMD", "shearfarm-coordinator", "health", "--addr", "http://127.0.0.1:50051"]
      interval: 10s
      timeout: 5s
      start_period: 30s
      retries: 3
    stop_signal: SIGTERM
    stop_grace_period: 60s
    restart: unless-stopped

  worker:
    image: shearfarm:0.1.0
    command:
      - shearfarm-worker
      - --coordinator
      - http://coordinator:50051
      - --token-file
      - /run/secrets/token
      - --exit-when-idle
      - --drain-grace
      - "60"
    secrets:
      - token
    depends_on:
      coordinator:
        condition: service_healthy
    healthcheck:
      disable: true
    deploy:
      replicas: 2
      resources:
        limits:
          cpus: "2"
    stop_signal: SIGTERM
    stop_grace_period: 90s
    restart: on-failure

volumes:
  shearfarm-state: {}

secrets:
  token:
    file: ./token
