# The deployment across hosts of deploy/configs/multi-host.toml on one Docker host, one
# container per host: `router` (the secure router and the recorder), `roles` and `sim`.
# Each container runs exactly the documented command of its host. Before `docker compose up`:
#   triplebus certs ./tls --router-host router.lab --router-host 127.0.0.1 \
#       --listen tls/0.0.0.0:7447 --connect tls/router.lab:7447
# and build the image (deploy/Dockerfile). The file is checked against the Compose
# Specification's JSON schema by deploy/tests/test_service_files.py.
name: triplebus

x-triplebus: &triplebus
  image: triplebus:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  restart: on-failure
  volumes:
    - ./tls:/etc/triplebus/tls:ro
    - ./configs/multi-host.toml:/etc/triplebus/multi-host.toml:ro
    - triplebus-data:/var/lib/triplebus

services:
  router:
    <<: *triplebus
    command: ["triplebus", "router", "--config", "/etc/triplebus/tls/router.json5"]
    networks:
      lab:
        aliases: ["router.lab"]
  up-router:  # the router host's own processes (the recorder), in the router's network
    <<: *triplebus
    command: ["triplebus", "up", "/etc/triplebus/multi-host.toml", "--host", "router"]
    network_mode: "service:router"
    depends_on: [router]
  up-roles:
    <<: *triplebus
    command: ["triplebus", "up", "/etc/triplebus/multi-host.toml", "--host", "roles"]
    networks: [lab]
    depends_on: [router]
  up-sim:
    <<: *triplebus
    command: ["triplebus", "up", "/etc/triplebus/multi-host.toml", "--host", "sim"]
    networks: [lab]
    depends_on: [router]
    # The sim's sandbox makes namespaces and installs a seccomp filter for every program.
    security_opt: ["seccomp=unconfined", "apparmor=unconfined"]
    cap_add: ["SYS_ADMIN"]

networks:
  lab:

volumes:
  triplebus-data:
