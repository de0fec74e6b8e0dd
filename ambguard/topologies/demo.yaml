# The demo run: the paper's story on loopback Zenoh, every service its own process. The simulated rig
# runs at 30 Hz (inside the bi-stable band, paper §2.3), daq frames its blocks, monitor flags the
# persistent rub the shock leaves, relevitate recovers it through the rig's controller command port, the
# recorder writes everything to MCAP and the view saves the Rerun dashboard as an .rrd. `ambguard demo`
# launches it (ambguard/topology.py), sends the shock and writes the report; so does tests/test_chain.py.
#
# Built-in variables, set at launch: ${rig} the rig YAML (default: the packaged paper rig), ${rig_id}
# its id, ${port} the launcher's loopback endpoint, ${out} the output folder (logs go there too, one
# <service>.log each). Other variables are declared below with their defaults; `$$` is a literal `$`.
#
# A service is one stanza: `command` (an `ambguard` subcommand) and `args`; `after`, the stanzas that must
# be ready first; `ready`, what it shows on the bus before it counts as ready (always its liveliness token
# and its Health saying RUNNING, which it sends once all it subscribes and publishes is declared; also
# `health_counters`, or `publishes` a registry topic); `stop_signal`, `stop_timeout_s`. A service stops
# once every service that starts after it has exited, so a sink starts first and stops last.
# `restart`, `host` and `identity` are for the service units of a deployment (the launcher starts local
# services only).
#
# Start order: the four sinks side by side (monitor, relevitate, the recorder and the view), then daq,
# then the rig, whose first block flows to all.
schema_version: 1
name: demo
description: simulated rig -> daq -> monitor -> relevitate -> rig, recorded and viewed, on loopback Zenoh

variables:
  speed_hz: 30.0          # rotor speed, inside the bi-stable band (paper §2.3)
  duration_s: 8.0         # simulated seconds the rig runs, then it exits
  pace: "1"               # simulated seconds per wall second (or max); the closed loop runs in real time
  seed: 0                 # sensor noise seed
  method: occ             # re-levitation method, or a fall-back list (ambguard relevitate --method)

bus:
  # The launcher's session is a Zenoh router on tcp/127.0.0.1:${port} (scouting off); every service is
  # its client, as in a plant (deploy/zenoh/service-client.json5), so a block is never published before
  # the route to a sink that is already up exists.
  service_args: [--zenoh-cfg, 'mode:"client"', --zenoh-cfg, 'connect/endpoints:["tcp/127.0.0.1:${port}"]',
                 --zenoh-cfg, "listen/endpoints:[]"]

services:
  monitor:
    command: monitor
    args: [--rig, "${rig}", --incident-dir, "${out}/incidents"]
    ready:
      timeout_s: 120        # a first run on a machine compiles the kernel: 10-26 s seen on a loaded host
    identity: monitor

  relevitate:
    command: relevitate
    args: [--rig, "${rig}", --mode, auto, --method, "${method}"]
    identity: relevitate

  record:
    command: record
    args: [--rig, "${rig}", -o, "${out}/recordings"]
    stop_timeout_s: 40      # drains its queue and finishes the file (its writer join is bounded by 30 s)
    identity: record

  view:
    command: view
    args: [--rig, "${rig}", --save, "${out}/live.rrd"]   # headless: the Rerun dashboard as a file
    stop_timeout_s: 30              # SIGTERM: drains, sends the last columns, closes the .rrd
    identity: view

  daq:
    command: daq
    args: [--rig, "${rig}"]
    after: [monitor, record, view]   # its frames reach every sink from the first one
    identity: daq

  rig:
    command: rig
    args: [--rig, "${rig}", --speed-hz, "${speed_hz}", --duration-s, "${duration_s}", --pace, "${pace}",
           --seed, "${seed}"]
    after: [daq, relevitate]   # its first block goes to daq and the recorder; its command port to relevitate
    ready:
      token: sim_rig        # the service name it declares on the bus
      publishes: raw        # its first block: the command port is subscribed before the first block
      timeout_s: 180        # loads the compiled kernel and warms the simulation up first
    identity: rig          # the router's identity of the AMB controller (sim_rig or the real adapter)
