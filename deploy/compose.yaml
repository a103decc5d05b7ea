# crashfit on one host with docker compose: PostgreSQL, two API instances behind nginx, and two
# compute workers. Every crashfit process shares the one job store; any API instance accepts a
# job and any worker with a free slot claims it (docs/service.md, "Several instances on one
# PostgreSQL database").
#
#   export CRASHFIT_TOKEN="$(openssl rand -hex 16)" POSTGRES_PASSWORD="$(openssl rand -hex 16)"
#   docker compose -f deploy/compose.yaml up --build
#   curl -H "Authorization: Bearer $CRASHFIT_TOKEN" http://localhost:8080/v1/fits
#
# Scale the compute with `docker compose -f deploy/compose.yaml up --scale worker=4`.
name: crashfit

x-crashfit: &crashfit
  build:
    context: ..
  image: crashfit:local
  restart: unless-stopped
  environment:
    CRASHFIT_DATABASE_URL: postgres://crashfit:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/crashfit
    CRASHFIT_TOKEN: ${CRASHFIT_TOKEN:?set CRASHFIT_TOKEN}
    RUST_LOG: info
  depends_on:
    postgres:
      condition: service_healthy

services:
  postgres:
    image: postgres:17-bookworm
    restart: unless-stopped
    environment:
      POSTGRES_USER: crashfit
      POSTGRES_DB: crashfit
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U crashfit -d crashfit"]
      interval: 5s
      timeout: 3s
      retries: 10

  # API-only instances: they validate, queue, answer reads and stream events; no jobs run here.
  api:
    <<: *crashfit
    command: ["serve", "--addr", "0.0.0.0:8080", "--workers", "0", "--log-format", "json"]
    deploy:
      replicas: 2

  # Compute: claim jobs from the store, renew their leases, write results back. No listener, so
  # the image's HTTP health check does not apply; a worker that loses its database exits and is
  # restarted.
  worker:
    <<: *crashfit
    command: ["worker", "--workers", "1", "--log-format", "json"]
    healthcheck:
      disable: true
    stop_grace_period: 10s
    deploy:
      replicas: 2

  proxy:
    image: nginx:1.27-alpine
    restart: unless-stopped
    ports:
      - "8080:80"
    volumes:
      - ./nginx.conf:/etc/nginx/conf.d/default.conf:ro
    depends_on:
      - api

volumes:
  postgres-data:
