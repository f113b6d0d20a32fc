# One image for every service of docker-compose.yaml (and the Helm chart's user deployment): the
# project with its PostgreSQL extra. SUMO comes with the eclipse-sumo wheel; torch 2.13 as the
# project pins it (a CPU-only build of it keeps the image small).
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends git && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/ilsg
COPY . /opt/ilsg
RUN pip install --no-cache-dir -e '.[dashboard]'
ENV ILSG_HOME=/data DAGSTER_HOME=/opt/dagster/home
RUN mkdir -p /data /opt/dagster/home
EXPOSE 3000 4000 8080
