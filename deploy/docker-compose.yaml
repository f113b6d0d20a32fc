# ilsg past one machine, on one host: PostgreSQL (the Dagster instance and the Optuna studies), the
# code server (the definitions; launched runs execute in its container, next to the data root), the
# webserver (the UI) and the daemon (sensors, automation, the schedule, the run queue).
#   docker compose -f deploy/docker-compose.yaml up -d --build     # UI on http://localhost:3000
# More tuning machines join a study with the same URL: `ilsg tune --study NAME` (README "Past one machine").
name: ilsg

x-ilsg: &ilsg
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  image: ilsg:latest
  environment: &env
    # psycopg2 is the driver dagster-postgres is built for (pipelines/learning/studies.py).
    ILSG_POSTGRES_URL: postgresql+psycopg2://ilsg:${ILSG_POSTGRES_PASSWORD:-ilsg}@postgres:5432/ilsg
    ILSG_HOME: /data
    ILSG_PROFILE: ${ILSG_PROFILE:-quick}
    DAGSTER_HOME: /opt/dagster/home
  volumes:
    - ./dagster.yaml:/opt/dagster/home/dagster.yaml:ro
    - ./workspace.yaml:/opt/dagster/home/workspace.yaml:ro
    - dagster-logs:/opt/dagster/home/logs
  depends_on:
    postgres:
      condition: service_healthy
  restart: unless-stopped

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: ilsg
      POSTGRES_PASSWORD: ${ILSG_POSTGRES_PASSWORD:-ilsg}
      POSTGRES_DB: ilsg
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U ilsg -d ilsg"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  code:
    <<: *ilsg
    command: ["dagster", "code-server", "start", "-h", "0.0.0.0", "-p", "4000", "-m", "ilsg_assets.definitions",
              "--location-name", "ilsg"]
    volumes:
      - ./dagster.yaml:/opt/dagster/home/dagster.yaml:ro
      - dagster-logs:/opt/dagster/home/logs
      - ilsg-data:/data
    healthcheck:
      test: ["CMD", "dagster", "api", "grpc-health-check", "-p", "4000"]
      interval: 10s
      timeout: 5s
      retries: 12

  webserver:
    <<: *ilsg
    command: ["dagster-webserver", "-h", "0.0.0.0", "-p", "3000", "-w", "/opt/dagster/home/workspace.yaml"]
    ports:
      - "3000:3000"
    depends_on:
      postgres:
        condition: service_healthy
      code:
        condition: service_healthy

  daemon:
    <<: *ilsg
    command: ["dagster-daemon", "run", "-w", "/opt/dagster/home/workspace.yaml"]
    depends_on:
      postgres:
        condition: service_healthy
      code:
        condition: service_healthy

volumes:
  postgres-data:
  ilsg-data:
  dagster-logs:
