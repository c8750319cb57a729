# docker-compose.yml: the Shearwater service as two containers, with the settings of the plain commands
# (`bash scripts/run.sh`): SHEARWATER_* variables, read by the one Settings class (server/app/core/settings.py).
#
#   docker compose up --build        then open http://127.0.0.1:8000/
#
# backend:  the MPI rank pool (mpirun -np $SHEARWATER_RANKS swpool ...) under the supervisor
#           (python -m app.pool_runner), which restarts it when it dies or sticks. swpool binds
#           tcp://0.0.0.0:5555 inside the compose network only: no port is published.
# frontend: the FastAPI server and viewer, connecting to tcp://backend:5555 (pool_manage false:
#           it reports 503 + Retry-After while the backend restarts the pool). Published on the
#           host's loopback only.
# Both see the data sets at the same paths: data/ read-only, uploads in a shared volume (the
# frontend writes them, the pool reads them as its second --data-dir).

x-shearwater-settings: &settings
  SHEARWATER_RANKS: "${SHEARWATER_RANKS:-2}"
  SHEARWATER_DATA_DIRS: '["/srv/shearwater/data"]'
  SHEARWATER_UPLOAD_DIR: /srv/shearwater/uploads
  SHEARWATER_DEFAULT_DATASET: cthead
  SHEARWATER_MAX_UPLOAD_BYTES: "536870912"
  SHEARWATER_LOG_LEVEL: info

services:
  backend:
    build:
      context: .
      dockerfile: docker/Dockerfile.backend
    environment:
      <<: *settings
      SHEARWATER_POOL_MANAGE: "true"
      SHEARWATER_POOL_BIND_ENDPOINT: tcp://0.0.0.0:5555       # swpool --endpoint
      SHEARWATER_POOL_ENDPOINT: tcp://127.0.0.1:5555          # the supervisor's own heartbeat connection
      SHEARWATER_POOL_CACHE_DIR: /srv/shearwater/cache
      SHEARWATER_MPIRUN_ARGS: '["--mca", "pml", "ob1", "--bind-to", "none"]'  # btl and interfaces: the supervisor's
    volumes:
      - ./data:/srv/shearwater/data:ro
      - uploads:/srv/shearwater/uploads
    expose:
      - "5555"                     # reachable from the frontend only
    shm_size: 1gb                  # Open MPI's shared-memory transport (vader)
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "/opt/venv/bin/python", "-c",
             "import json,zmq; s=zmq.Context().socket(zmq.DEALER); s.setsockopt(zmq.LINGER,0); s.setsockopt(zmq.RCVTIMEO,3000); s.connect('tcp://127.0.0.1:5555'); s.send_multipart([b'', b'{\"v\":1,\"type\":\"ping\",\"id\":\"hc\"}']); assert json.loads(s.recv_multipart()[1])['ok']"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s

  frontend:
    build:
      context: .
      dockerfile: docker/Dockerfile.frontend
    environment:
      <<: *settings
      SHEARWATER_HOST: 0.0.0.0                                # inside the container; published on loopback below
      SHEARWATER_ALLOW_OPEN: "true"                           # 0.0.0.0 without a token is safe here: loopback-only port
      SHEARWATER_API_TOKEN: "${SHEARWATER_API_TOKEN:-}"       # optional: set it in the environment to require a token
      SHEARWATER_PORT: "8000"
      SHEARWATER_POOL_MANAGE: "false"
      SHEARWATER_POOL_ENDPOINT: tcp://backend:5555
    volumes:
      - ./data:/srv/shearwater/data:ro
      - ./results:/opt/shearwater/results:ro
      - uploads:/srv/shearwater/uploads
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      - backend
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s

volumes:
  uploads:
