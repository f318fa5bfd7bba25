# A second cell (HDT_CELL=cell1) through the same router, beside cell0: its own twin, simulation twin,
# perception, planner and camera. Keys are hdt/cell1/..., so nothing crosses between the cells.
#
#   docker compose -f docker/compose.yaml -f docker/compose.cell1.yaml up --build
#
# One API can serve one cell (its HDT_CELL); GET /api/v1/cells on any API lists every cell whose services
# are alive on the router. For a dashboard of cell1, copy the api service with HDT_CELL: cell1 and
# another host port. For a cell on another machine, run these services there with
# HDT_ZENOH_CONNECT=tcp/<router host>:7447 or a router of its own (docs/deployment.md).

x-cell1: &cell1
  image: hdt:latest
  environment: &cell1-env
    HDT_CELL: cell1
    HDT_ZENOH_MODE: client
    HDT_ZENOH_CONNECT: tcp/zenoh:7447
    HDT_LOG_LEVEL: ${HDT_LOG_LEVEL:-INFO}
  volumes:
    - hdt-data:/data
  restart: unless-stopped
  depends_on: &cell1-on-router
    zenoh:
      condition: service_healthy
  healthcheck:
    test: ["CMD-SHELL", "hdt health \"$$HDT_SERVICE\""]
    interval: 10s
    timeout: 8s
    retries: 3
    start_period: 60s

services:
  twin-cell1:
    <<: *cell1
    environment:
      <<: *cell1-env
      HDT_SERVICE: twin
    command: ["serve", "twin"]

  simtwin-cell1:
    <<: *cell1
    environment:
      <<: *cell1-env
      HDT_SERVICE: simtwin
    command: ["serve", "simtwin", "--seed", "1"]

  perception-cell1:
    <<: *cell1
    environment:
      <<: *cell1-env
      HDT_SERVICE: perception
    command: ["serve", "perception", "--cameras-file", "pose_data/demo/cameras.json"]

  planner-cell1:
    <<: *cell1
    environment:
      <<: *cell1-env
      HDT_SERVICE: planner
    command: ["serve", "planner", "--controller", "switcher"]
    depends_on:
      <<: *cell1-on-router
      simtwin-cell1:
        condition: service_healthy

  camera-cell1:
    <<: *cell1
    environment:
      <<: *cell1-env
      HDT_SERVICE: replay
    command: ["replay", "h36m:pose_data/demo/data_3d_h36m.npz", "--subject", "W04", "--action", "PickPlace 00",
              "--camera", "0", "--keypoints-only", "--cameras-file", "pose_data/demo/cameras.json", "--loop",
              "--wait", "60"]
    depends_on:
      <<: *cell1-on-router
      perception-cell1:
        condition: service_healthy
