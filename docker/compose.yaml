# A local EgoEngine deployment: a Prefect server (UI on http://127.0.0.1:4200), a one-shot
# service that creates the work pool and registers prefect.yaml's deployments, a CPU worker
# and a GPU worker, all sharing one store volume mounted at /data. From the repository root:
#   docker build -f docker/Dockerfile -t egoengine:cpu .
#   docker build -f docker/Dockerfile.cuda -t egoengine:cuda .
#   docker compose -f docker/compose.yaml up
# then start a conversion from the UI with videos under /data/in and the store /data/store
# (copy episodes into the volume, e.g. `docker compose cp ./episodes cpu-worker:/data/in`).
# The GPU worker needs the NVIDIA container toolkit; drop it (or `--scale gpu-worker=0`)
# on a machine without one.
x-worker-env: &worker-env
  PREFECT_API_URL: http://prefect-server:4200/api
  EGOENGINE_ROOT: /opt/egoengine

services:
  prefect-server:
    image: egoengine:cpu
    entrypoint: ["prefect"]
    command: ["server", "start", "--host", "0.0.0.0", "--port", "4200"]
    environment:
      PREFECT_HOME: /data/prefect-server
      PREFECT_SERVER_ANALYTICS_ENABLED: "false"
    ports: ["127.0.0.1:4200:4200"]
    volumes: ["store:/data"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:4200/api/health')"]
      interval: 5s
      retries: 30

  deploy:
    image: egoengine:cpu
    entrypoint: ["sh", "-c"]
    command:
      - >-
        (prefect work-pool inspect egoengine-process >/dev/null 2>&1 ||
        prefect work-pool create egoengine-process --type process) &&
        prefect --no-prompt deploy --all
    working_dir: /opt/egoengine
    environment: *worker-env
    depends_on:
      prefect-server: {condition: service_healthy}

  cpu-worker:
    image: egoengine:cpu
    entrypoint: ["prefect"]
    command: ["worker", "start", "--pool", "egoengine-process", "--name", "cpu-worker"]
    working_dir: /opt/egoengine
    environment: *worker-env
    volumes: ["store:/data"]
    depends_on:
      deploy: {condition: service_completed_successfully}

  gpu-worker:
    image: egoengine:cuda
    entrypoint: ["prefect"]
    command: ["worker", "start", "--pool", "egoengine-process", "--name", "gpu-worker"]
    working_dir: /opt/egoengine
    environment: *worker-env
    volumes: ["store:/data"]
    depends_on:
      deploy: {condition: service_completed_successfully}
    deploy:
      resources:
        reservations:
          devices: [{driver: nvidia, count: 1, capabilities: [gpu]}]

volumes:
  store: {}
