# A plant: one rig's services on named hosts, every one a TLS client of the plant router with its own
# identity (the router's ACL grants per identity, deploy/README.md). Not for the local launcher (it starts
# local services only); the service units come from it, one host at a time:
#
#   ambguard units deploy/topology/plant.yaml --host amb-daq -o /etc/systemd/system --rig /etc/ambguard/rigs/paper-rig.yaml
#   systemctl daemon-reload && systemctl enable --now ambguard-plant.target
#
# Each unit gets its identity's client config (<etc>/zenoh/clients/<identity>.json5, from deploy/zenoh/), the
# router's address (--router, default tls/amb-router:7447) and its private key as a systemd credential;
# `ambguard certs` makes the certificates, with the router's name in its own.
#
# Hosts: amb-router (the router), amb-rig (next to the AMB controller), amb-daq (acquisition, recording),
# amb-mon (monitoring and the re-levitation supervisor), amb-hmi (the operator's view).
schema_version: 1
name: plant
description: one rig's services on five hosts, clients of one router with mTLS and a default-deny ACL

x-service: &service
  restart: always

services:
  router:
    <<: *service
    command: router
    args: [run]
    host: amb-router
    identity: router
    ready:
      token: router         # the router declares no token; the units need none (Type=simple)

  # The AMB controller's side. No adapter for a real controller's data and command ports exists yet (see
  # x-planned); the simulated rig stands in for it with the same bus contract (raw blocks, the command port).
  # On a real rig: drop this stanza and give daq `--source udp --udp-bind <host>:47100` instead.
  rig:
    <<: *service
    command: rig
    args: [--rig, "${rig}"]
    after: [router]
    host: amb-rig
    identity: rig
    ready:
      token: sim_rig
      publishes: raw
      timeout_s: 180

  record:
    <<: *service
    command: record
    args: [--rig, "${rig}", -o, "${out}/recordings", --retain-gb, "200"]
    host: amb-daq
    identity: record
    stop_timeout_s: 40      # drains its queue and finishes the file

  daq:
    <<: *service
    command: daq
    args: [--rig, "${rig}"]
    after: [record]
    host: amb-daq
    identity: daq

  monitor:
    <<: *service
    command: monitor
    args: [--rig, "${rig}", --incident-dir, "${out}/incidents"]
    after: [daq]
    host: amb-mon
    identity: monitor

  relevitate:
    <<: *service
    command: relevitate
    args: [--rig, "${rig}", --mode, auto]
    after: [monitor]
    host: amb-mon
    identity: relevitate

  view:
    command: view
    args: [--rig, "${rig}", --serve-web, --web-port, "9090"]   # a web viewer on the HMI's loopback
    after: [monitor]
    restart: on-failure
    host: amb-hmi
    identity: view

# Declared, not yet started: its `ambguard` command does not exist yet. tests/test_units.py checks it as a stanza
# of `services:` as soon as its command exists in ambguard/cli.py COMMANDS; then move it up.
x-planned:
  adapter:                  # the real AMB controller's data port (UDP) and command port on the bus
    <<: *service
    command: adapter
    args: [--rig, "${rig}", --controller, "${controller}"]
    host: amb-rig
    identity: rig
