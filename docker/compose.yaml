# The hdt services as containers around a Zenoh router.
#   docker compose -f docker/compose.yaml up --build
# Every hdt service is a Zenoh client of the router (tcp/zenoh:7447); your own
# subscribers connect to localhost:7447 (published below).
name: hdt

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
  depends_on:
    - zenoh
  restart: unless-stopped

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"
    restart: unless-stopped

  twin:
    <<: *hdt
    command: ["serve", "twin"]

  simtwin:
    <<: *hdt
    command: ["serve", "simtwin"]

  # A worker replayed from the bundled sample until a camera pipeline feeds the twin.
  replay:
    <<: *hdt
    command: ["replay", "h36m:pose_data/sample/data_3d_h36m.npz", "--subject", "S9", "--action", "Reach", "--loop"]

  viz:
    <<: *hdt
    command: ["viz", "--serve", "--bind", "0.0.0.0"]
    ports:
      - "9090:9090"
      - "9877:9877"
    profiles: ["viz"]
