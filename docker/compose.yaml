# docker compose -f docker/compose.yaml up
# Host prerequisite (once per boot):
#   sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0
services:
  bench-server:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: bench-server:latest
    network_mode: host          # the host's vcan0 and loopback; endpoints bind 127.0.0.1
    volumes:
      - bench-data:/data        # timing logs and the numba cache
    stop_signal: SIGTERM        # the server finishes the cycle, flushes the log, exits 0
    stop_grace_period: 10s
    restart: "no"

volumes:
  bench-data:
