# A zenoh router, posedot (client of the router) and the simulator.
#   docker compose -f docker/compose.yaml up --build
# Not run on the development machines (no docker engine there); it mirrors the tested
# configuration: tests/test_service_ops.py runs two posedot instances behind a router.
#
# The router is reachable only on the compose network: no port is published, so nothing
# outside can put poses or estimates without authentication. To open it to a lab network,
# run it with config/zenoh-router-secure.json5 (TLS, a users file, access control; tested by
# tests/test_security.py): uncomment the lines marked "secure" and put the router's
# certificate, key and users file in docker/secrets/ (posedot then joins with
# config/zenoh-tls-auth.json5).
services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    # secure: command: ["-c", "/etc/zenoh/zenoh-router-secure.json5"]
    # secure: volumes: ["../config/zenoh-router-secure.json5:/etc/zenoh/zenoh-router-secure.json5:ro", "./secrets:/etc/zenoh/tls:ro"]
    # secure: ports: ["7447:7447"]
    restart: unless-stopped

  posedot:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    depends_on: [zenoh-router]
    environment:
      POSEDOT_INSTANCE: posedot-1
      POSEDOT_ESTIMATOR__MODES: '["centered", "causal"]'
    # its history on disk: kept across restarts and new containers
    volumes: ["posedot-history:/data"]
    # posedot serve exits 3 when a thread died or stalled (its watchdog): restart it. Its client
    # configuration waits for the router instead of exiting; the image's healthcheck asks its @status.
    restart: unless-stopped

  simulator:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    depends_on:
      posedot: {condition: service_healthy}
    command: ["simulate", "--bodies", "5", "--rate", "200", "--connect", "tcp/zenoh-router:7447", "--wait", "60"]
    healthcheck: {disable: true}
    restart: on-failure

volumes:
  posedot-history:
