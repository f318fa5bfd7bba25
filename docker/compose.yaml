# The hdt services as containers around a Zenoh router: the same topology as `hdt up`.
#
#   export HDT_API_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))')
#   docker compose -f docker/compose.yaml up --build          # or docker-compose (1.29+)
#
# Every hdt service is a Zenoh client of the router (tcp/zenoh:7447, HDT_ZENOH_MODE=client); each waits for
# the router, and the ones that need another for it, to be healthy. Published on this host's loopback only:
# the API and dashboard (http://127.0.0.1:8000/#token=$HDT_API_TOKEN), the router (tcp/127.0.0.1:7447, for
# your own subscribers and `hdt` commands with --connect tcp/127.0.0.1:7447) and, with `--profile viz`,
# the Rerun web viewer (http://127.0.0.1:9090). The task store and the recordings live in the volume
# hdt-data (/data in every container).
#
# A second cell through the same router: docker/compose.cell1.yaml (see its header), or set HDT_CELL.

x-hdt: &hdt
  image: hdt:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment: &hdt-env
    HDT_CELL: ${HDT_CELL:-cell0}
    HDT_ZENOH_MODE: client
    HDT_ZENOH_CONNECT: tcp/zenoh:7447
    HDT_LOG_LEVEL: ${HDT_LOG_LEVEL:-INFO}
  volumes:
    - hdt-data:/data
  restart: unless-stopped
  depends_on: &on-router
    zenoh:
      condition: service_healthy
  healthcheck: &health
    test: ["CMD-SHELL", "hdt health \"$$HDT_SERVICE\""]
    interval: 10s
    timeout: 8s
    retries: 3
    # a new container compiles its numba kernels and builds its object codebooks before it is up
    # (docs/deployment.md: 74 s for the whole demo from empty caches on a 2-core machine)
    start_period: 180s

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    # The REST plugin (container-local port 8000, not published) answers the health check.
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "8000"]
    ports:
      - "127.0.0.1:7447:7447"
    restart: unless-stopped
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O /dev/null http://127.0.0.1:8000/@/local/router || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 5s

  twin:
    <<: *hdt
    environment:
      <<: *hdt-env
      HDT_SERVICE: twin
    command: ["serve", "twin"]

  simtwin:
    <<: *hdt
    environment:
      <<: *hdt-env
      HDT_SERVICE: simtwin
      HDT_SIMTWIN__OBJECTS: estimated  # the task's target from the object estimator (drop with the objects service)
    command: ["serve", "simtwin"]

  perception:
    <<: *hdt
    environment:
      <<: *hdt-env
      HDT_SERVICE: perception
    # the bundled cell's floor is 0.8 m below the bench top: perception stands the worker on it
    command: ["serve", "perception", "--cameras-file", "pose_data/demo/cameras.json", "--placement", "floor-scale",
              "--floor-z", "-0.8"]

  # 6D pose of the task's cube from the simulation twin's depth camera (hdt serve objects; docs/objects.md).
  objects:
    <<: *hdt
    environment:
      <<: *hdt-env
      HDT_SERVICE: objects
    command: ["serve", "objects", "--objects", "pose_data/demo/objects/objects.toml", "--source", "simtwin:bench",
              "--rate", "10"]
    depends_on:
      <<: *on-router
      simtwin:
        condition: service_healthy

  planner:
    <<: *hdt
    environment:
      <<: *hdt-env
      HDT_SERVICE: planner
      HDT_PLANNER__OBJECTS: estimated  # as the simulation twin
    command: ["serve", "planner", "--controller", "switcher"]
    # the loop's thread asks for SCHED_FIFO (HDT_PLANNER__REALTIME_PRIORITY, default 10): a robot's control loop
    # should not wait behind the other processes of a busy machine; without the capability it says so and runs
    # under the normal scheduler. A Docker host whose kernel groups real-time time (CONFIG_RT_GROUP_SCHED) also
    # needs cpu_rt_runtime for this service.
    cap_add: [SYS_NICE]
    depends_on:
      <<: *on-router
      simtwin:
        condition: service_healthy

  api:
    <<: *hdt
    environment:
      <<: *hdt-env
      HDT_SERVICE: api
      HDT_API_TOKEN: ${HDT_API_TOKEN:?set HDT_API_TOKEN to a secret of your own; the API listens beyond loopback inside the compose network}
    # 0.0.0.0 inside the container; the host sees it on its loopback only (ports below).
    command: ["serve", "api", "--host", "0.0.0.0", "--port", "8000", "--db", "/data/api/hdt.db"]
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      <<: *on-router
      twin:
        condition: service_healthy

  # The worker: the bundled recorded clip's camera keypoints, published as a camera would, until your own
  # camera or detector publishes hdt/<cell>/human/<track>/keypoints2d (README: connect your own cameras).
  camera:
    <<: *hdt
    environment:
      <<: *hdt-env
      HDT_SERVICE: replay
    command: ["replay", "h36m:pose_data/demo/data_3d_h36m.npz", "--subject", "W04", "--action", "PickPlace 00",
              "--camera", "0", "--keypoints-only", "--cameras-file", "pose_data/demo/cameras.json", "--loop",
              "--wait", "60"]
    depends_on:
      <<: *on-router
      perception:
        condition: service_healthy

  # The Rerun web viewer of the live twin, with a recording in the volume: --profile viz.
  viz:
    <<: *hdt
    environment:
      <<: *hdt-env
      HDT_SERVICE: viz
    command: ["viz", "--serve", "--bind", "0.0.0.0", "--save", "/data/recordings/live.rrd"]
    ports:
      - "127.0.0.1:9090:9090"
      - "127.0.0.1:9877:9877"
    profiles: ["viz"]

volumes:
  hdt-data:
