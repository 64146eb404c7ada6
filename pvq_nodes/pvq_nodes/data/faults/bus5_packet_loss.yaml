# The Bus5 inverter runs on a test host of its own (a network namespace, docs/multi-host.md) that drops 30 % of
# the SCADA domain's datagrams it receives and 30 % of those it sends (nftables, random; the physics plane's
# domain passes) for the whole run: its telemetry (best effort) arrives with gaps, its commands (reliable) are
# retransmitted and still delivered. Unlike loss30 (the application-layer fault layer, reproducible from the
# seed) the drops are real and not reproducible; they also hit the SCADA domain's DDS discovery and heartbeats.
# Needs root, `ip` and `nft`.
description: inverter_bus5 on a test host that drops 30 % of its SCADA datagrams each way (real network fault; root)
faults:
  network:
    hosts: [inverter_bus5]
    actions:
      - {at_s: 0.0, host: inverter_bus5, loss_pct: 30}
