# A zenoh router, posedot (client of the router) and the simulator.
#   docker compose -f docker/compose.yaml up --build
# Not run on the development machines (no docker engine there); it mirrors the tested
# configuration: tests/test_service_ops.py runs two posedot instances behind a router.
services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "7447:7447"

  posedot:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    depends_on: [zenoh-router]
    environment:
      POSEDOT_INSTANCE: posedot-1
      POSEDOT_ESTIMATOR__MODES: '["centered", "causal"]'

  simulator:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    depends_on: [zenoh-router, posedot]
    command: ["simulate", "--bodies", "5", "--rate", "200", "--connect", "tcp/zenoh-router:7447"]
