# The deployment across hosts of deploy/configs/multi-host.toml on one Docker host, one
# container per host: `router` (the secure router; `up-router` runs the recorder in its
# network), `roles` and `sim`. Each container runs exactly the documented command of its host
# (docs/DEPLOY.md) and is given only its own identities' files, never the CA's key.
# Before `docker compose up`, on the Docker host (the files' paths are the same inside):
#   triplebus certs /etc/triplebus/tls --router-host router.lab --router-host 127.0.0.1 \
#       --listen tls/0.0.0.0:7447 --connect tls/router.lab:7447
#   cp deploy/configs/multi-host.toml /etc/triplebus/
# and build the image (deploy/Dockerfile; .dockerignore keeps keys and passwords out of it).
# The file is checked against the Compose Specification's JSON schema by
# deploy/tests/test_service_files.py.
name: triplebus

x-triplebus: &triplebus
  image: triplebus:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  restart: on-failure

services:
  router:
    <<: *triplebus
    command: ["triplebus", "router", "--config", "/etc/triplebus/tls/router.json5"]
    volumes:
      - /etc/triplebus/tls/ca.pem:/etc/triplebus/tls/ca.pem:ro
      - /etc/triplebus/tls/router.pem:/etc/triplebus/tls/router.pem:ro
      - /etc/triplebus/tls/router-key.pem:/etc/triplebus/tls/router-key.pem:ro
      - /etc/triplebus/tls/users.txt:/etc/triplebus/tls/users.txt:ro
      - /etc/triplebus/tls/router.json5:/etc/triplebus/tls/router.json5:ro
    networks:
      lab:
        aliases: ["router.lab"]
  up-router:  # the router host's own processes (the recorder), in the router's network
    <<: *triplebus
    command: ["triplebus", "up", "/etc/triplebus/multi-host.toml", "--host", "router"]
    network_mode: "service:router"
    depends_on: [router]
    volumes:
      - /etc/triplebus/multi-host.toml:/etc/triplebus/multi-host.toml:ro
      - /etc/triplebus/tls/ca.pem:/etc/triplebus/tls/ca.pem:ro
      - /etc/triplebus/tls/recorder.pem:/etc/triplebus/tls/recorder.pem:ro
      - /etc/triplebus/tls/recorder-key.pem:/etc/triplebus/tls/recorder-key.pem:ro
      - /etc/triplebus/tls/recorder.node.toml:/etc/triplebus/tls/recorder.node.toml:ro
      - triplebus-router:/var/lib/triplebus
  up-roles:
    <<: *triplebus
    command: ["triplebus", "up", "/etc/triplebus/multi-host.toml", "--host", "roles"]
    networks: [lab]
    depends_on: [router]
    volumes:
      - /etc/triplebus/multi-host.toml:/etc/triplebus/multi-host.toml:ro
      - /etc/triplebus/tls/ca.pem:/etc/triplebus/tls/ca.pem:ro
      - /etc/triplebus/tls/library.pem:/etc/triplebus/tls/library.pem:ro
      - /etc/triplebus/tls/library-key.pem:/etc/triplebus/tls/library-key.pem:ro
      - /etc/triplebus/tls/library.node.toml:/etc/triplebus/tls/library.node.toml:ro
      - /etc/triplebus/tls/simplifier.pem:/etc/triplebus/tls/simplifier.pem:ro
      - /etc/triplebus/tls/simplifier-key.pem:/etc/triplebus/tls/simplifier-key.pem:ro
      - /etc/triplebus/tls/simplifier.node.toml:/etc/triplebus/tls/simplifier.node.toml:ro
      - /etc/triplebus/tls/solver.pem:/etc/triplebus/tls/solver.pem:ro
      - /etc/triplebus/tls/solver-key.pem:/etc/triplebus/tls/solver-key.pem:ro
      - /etc/triplebus/tls/solver.node.toml:/etc/triplebus/tls/solver.node.toml:ro
      - /etc/triplebus/tls/summarizer.pem:/etc/triplebus/tls/summarizer.pem:ro
      - /etc/triplebus/tls/summarizer-key.pem:/etc/triplebus/tls/summarizer-key.pem:ro
      - /etc/triplebus/tls/summarizer.node.toml:/etc/triplebus/tls/summarizer.node.toml:ro
      - /etc/triplebus/tls/supervisor.pem:/etc/triplebus/tls/supervisor.pem:ro
      - /etc/triplebus/tls/supervisor-key.pem:/etc/triplebus/tls/supervisor-key.pem:ro
      - /etc/triplebus/tls/supervisor.node.toml:/etc/triplebus/tls/supervisor.node.toml:ro
      - triplebus-roles:/var/lib/triplebus
  up-sim:
    <<: *triplebus
    command: ["triplebus", "up", "/etc/triplebus/multi-host.toml", "--host", "sim"]
    networks: [lab]
    depends_on: [router]
    volumes:
      - /etc/triplebus/multi-host.toml:/etc/triplebus/multi-host.toml:ro
      - /etc/triplebus/tls/ca.pem:/etc/triplebus/tls/ca.pem:ro
      - /etc/triplebus/tls/sim.pem:/etc/triplebus/tls/sim.pem:ro
      - /etc/triplebus/tls/sim-key.pem:/etc/triplebus/tls/sim-key.pem:ro
      - /etc/triplebus/tls/sim.node.toml:/etc/triplebus/tls/sim.node.toml:ro
      - triplebus-sim:/var/lib/triplebus
    # The sim's sandbox makes namespaces and installs a seccomp filter for every program;
    # this container holds the sim's identity and nothing else.
    security_opt: ["seccomp=unconfined", "apparmor=unconfined"]
    cap_add: ["SYS_ADMIN"]

networks:
  lab:

volumes:
  triplebus-router:
  triplebus-roles:
  triplebus-sim:
