# tirevs next to SocketCAN can0:  docker compose -f docker/compose.yaml up -d --build
#
# can0 must be up on the host first (ip link set can0 up type can bitrate 250000; README.md,
# "Run as a service"): configuring an interface needs CAP_NET_ADMIN, which the container does
# not get. Opening a CAN_RAW socket needs no capability, so the daemon runs as its own
# non-root user with every capability dropped.
name: tirevs
services:
  tirevs:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: tirevs:0.1.0
    # SocketCAN interfaces live in the host's network namespace; a container's own network
    # namespace has no can0
    network_mode: host
    # docker-init as PID 1 passes SIGTERM on to tirevs (also while it is still importing,
    # when a PID 1 without a handler would ignore it) and reaps any child
    init: true
    restart: unless-stopped
    stop_grace_period: 20s
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    volumes:
      # the configuration, read-only: edit docker/tirevs.yaml (or point this at your own)
      - ./tirevs.yaml:/etc/tirevs/tirevs.yaml:ro
      # the checkpoint directory, for when the daemon writes checkpoints of its slow states
      # (tirevs/engine/checkpoint.py; no config key uses it yet): kept across container updates
      - tirevs-state:/var/lib/tirevs
      # numba's compiled code: compiled once per gateway, not at every container start
      - tirevs-cache:/var/cache/tirevs
    tmpfs:
      # the status file for the HEALTHCHECK, rewritten every second: in memory, not on flash
      - /run/tirevs:size=1m,mode=1777
      - /tmp:size=16m
    logging:
      driver: json-file
      options: {max-size: "10m", max-file: "3"}
volumes:
  tirevs-state:
  tirevs-cache:
