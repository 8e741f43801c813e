# twinrig HIL rig in containers: the emulated rig, the controller and the
# supervisor (PLC sequence, interlocks, OPC UA) as Zenoh clients of a zenohd
# router (the multi-host layout; locally, `twinrig experiment` needs no
# router). Run: docker compose up --build. Settings: config/compose.toml.
# The supervisor owns the rig: operate it over OPC UA on 127.0.0.1:4840.
# Without the zenohd image, `twinrig router` is the same router (README,
# "Across hosts"). The tests validate this file against the Compose
# Specification's JSON schema.

name: "twinrig"

services:
  zenohd:
    image: "eclipse/zenoh:1.10.2"
    # multicast scouting off, as everywhere in twinrig; clients connect by name
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports: ["127.0.0.1:7447:7447"]
    restart: "unless-stopped"

  emulator:
    build: "."
    image: "twinrig:latest"
    command: ["twinrig", "emulator", "--config", "/app/config/compose.toml"]
    depends_on: ["zenohd"]
    stop_signal: "SIGTERM"
    stop_grace_period: "5s"

  supervisor:
    image: "twinrig:latest"
    command: ["twinrig", "supervisor", "--config", "/app/config/compose.toml"]
    depends_on: ["zenohd", "emulator"]
    ports: ["127.0.0.1:4840:4840"]
    stop_signal: "SIGINT"
    stop_grace_period: "5s"

  controller:
    image: "twinrig:latest"
    command: ["twinrig", "controller", "--config", "/app/config/compose.toml", "--out", "/out/controller"]
    depends_on: ["zenohd", "emulator", "supervisor"]
    volumes: ["./out/compose:/out"]
    # SIGTERM: last command 0 V, results written, exit 0
    stop_signal: "SIGTERM"
    stop_grace_period: "10s"
