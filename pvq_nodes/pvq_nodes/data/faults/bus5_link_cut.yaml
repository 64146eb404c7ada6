# The real-network twin of bus5_outage: the Bus5 inverter runs on a test host of its own (a network namespace,
# docs/multi-host.md) and its SCADA link is cut from 0.6 s to 1.4 s of the variable_load case: nftables in its
# namespace drops every datagram of the SCADA domain's DDS ports both ways, while the physics plane's domain
# passes (docs/multi-host.md, "What a cut and a loss act on"). Telemetry (best effort) sent meanwhile is lost;
# commands (reliable) issued meanwhile are delivered once the link is back (DDS resumed within ~0.3 s of link-up
# here). The dispatcher sees the link LINK_LOST (QoS deadline, then liveliness) and the inverter reverts to its
# fallback after reversion_timeout_s. Needs root, `ip` and `nft`.
description: inverter_bus5 on a test host, its SCADA link cut from 0.6 s to 1.4 s (real network fault; root)
faults:
  network:
    hosts: [inverter_bus5]
    actions:
      - {at_s: 0.6, host: inverter_bus5, link: down}
      - {at_s: 1.4, host: inverter_bus5, link: up}
