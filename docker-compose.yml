# Secure multi-host deployment of the default building (docs/deployment.md, "Security", "Several
# machines" and "A campus across hosts"): a Zenoh router, the plant and the zone controllers, every
# link mutual TLS with the building's certificates and the building's access control on every node.
# Every service runs the same image and the same CLI as a local run; the endpoint, the building name
# and the credentials directory come from the environment.
#
# The zones run either one container per zone (profile "zones") or in two zone hosts of three zones
# each (profile "hosts": `zonempc zones --part i/2 --host h<i>`, a certificate zones-h<i> that speaks
# for its three zones only). Give one of the two profiles: both at once would run every zone twice.
#
# Credentials first (once): each service mounts only keys.json, ca.pem and its own certificate and
# key (never ca.key, never another node's key):
#   zonempc keys init office --host router --zone-host h1=1/2 --zone-host h2=2/2 --out keys/office/all
#   for n in router plant zone-central zone-west zone-east zone-north zone-above zone-below zones-h1 zones-h2; do
#     mkdir -m 700 keys/office/$n; cp -p keys/office/all/{keys.json,ca.pem,$n.pem,$n.key} keys/office/$n/
#   done
#
#   docker compose --profile zones up --build    # or: --profile hosts; the run goes to ./runs/compose-<UTC time>
#   docker compose logs -f plant

x-node: &node
  image: zonempc:latest
  restart: "no"
  depends_on: [router]
  environment: &env
    ZONEMPC_CONNECT: tls/router:7447   # multicast scouting is off: connect explicitly; "router" is in the certificate
    ZONEMPC_BUILDING: office
    ZONEMPC_KEYS: /keys
    RUST_LOG: error

services:
  router:
    build: .
    image: zonempc:latest
    environment: {ZONEMPC_KEYS: /keys, RUST_LOG: error}
    # with credentials a router may listen beyond loopback
    command: ["zonempc", "router", "--listen", "tls/0.0.0.0:7447"]
    ports: ["7447:7447/tcp"]
    volumes: ["./keys/office/router:/keys:ro"]

  plant:
    <<: *node
    # --wait-zones: zones may come up in any order; the plant starts stepping when all six are alive.
    # A plant never writes into a used run directory: each `up` gets its own (UTC time; $$ is compose's $)
    command: ["sh", "-c", "exec zonempc plant paper-six-offices --out /runs/compose-$$(date -u +%Y%m%d-%H%M%S) --wait-zones 120"]
    volumes: ["./runs:/runs", "./keys/office/plant:/keys:ro"]

  # zones get the scenario from the plant's queryable: they need only the endpoint, the building and
  # their own credentials
  zone-central:
    <<: *node
    profiles: [zones]
    command: ["zonempc", "zone", "central"]
    volumes: ["./keys/office/zone-central:/keys:ro"]
  zone-west:
    <<: *node
    profiles: [zones]
    command: ["zonempc", "zone", "west"]
    volumes: ["./keys/office/zone-west:/keys:ro"]
  zone-east:
    <<: *node
    profiles: [zones]
    command: ["zonempc", "zone", "east"]
    volumes: ["./keys/office/zone-east:/keys:ro"]
  zone-north:
    <<: *node
    profiles: [zones]
    command: ["zonempc", "zone", "north"]
    volumes: ["./keys/office/zone-north:/keys:ro"]
  zone-above:
    <<: *node
    profiles: [zones]
    command: ["zonempc", "zone", "above"]
    volumes: ["./keys/office/zone-above:/keys:ro"]
  zone-below:
    <<: *node
    profiles: [zones]
    command: ["zonempc", "zone", "below"]
    volumes: ["./keys/office/zone-below:/keys:ro"]

  # zone hosts: one process per slice of the zones (scenario order: central west east | north above
  # below), each zone still its own participant on the wire; a host per floor in a campus
  zones-h1:
    <<: *node
    profiles: [hosts]
    command: ["zonempc", "zones", "--part", "1/2", "--host", "h1"]
    volumes: ["./keys/office/zones-h1:/keys:ro"]
  zones-h2:
    <<: *node
    profiles: [hosts]
    command: ["zonempc", "zones", "--part", "2/2", "--host", "h2"]
    volumes: ["./keys/office/zones-h2:/keys:ro"]
