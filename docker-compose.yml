# Multi-host deployment of the default building (docs/deployment.md): a Zenoh router, the plant
# and one service per zone. Every service runs the same image and the same CLI as a local run;
# the endpoint and the building name come from the environment.
#
#   docker compose up --build          # the plant writes its run into ./runs/compose
#   docker compose logs -f plant
#
# To use the upstream router image instead of ours, replace the `router` service by:
#   image: eclipse/zenoh:1.10.2
#   command: ["-l", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]

x-node: &node
  image: zonempc:latest
  restart: "no"
  depends_on: [router]
  environment: &env
    ZONEMPC_CONNECT: tcp/router:7447   # multicast scouting is off: connect explicitly
    ZONEMPC_BUILDING: office
    RUST_LOG: error

services:
  router:
    build: .
    image: zonempc:latest
    command: ["zonempc", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447/tcp"]

  plant:
    <<: *node
    # --wait-zones: zones may come up in any order; the plant starts stepping when all six are alive.
    # A plant never writes into a used run directory: each `up` gets its own (UTC time; $$ is compose's $)
    command: ["sh", "-c", "exec zonempc plant paper-six-offices --out /runs/compose-$$(date -u +%Y%m%d-%H%M%S) --wait-zones 120"]
    volumes: ["./runs:/runs"]

  # zones get the scenario from the plant's queryable: they need only the endpoint and the building
  zone-central:
    <<: *node
    command: ["zonempc", "zone", "central"]
  zone-west:
    <<: *node
    command: ["zonempc", "zone", "west"]
  zone-east:
    <<: *node
    command: ["zonempc", "zone", "east"]
  zone-north:
    <<: *node
    command: ["zonempc", "zone", "north"]
  zone-above:
    <<: *node
    command: ["zonempc", "zone", "above"]
  zone-below:
    <<: *node
    command: ["zonempc", "zone", "below"]
