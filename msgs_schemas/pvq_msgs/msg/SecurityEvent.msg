# One security event on /security/events: a refusal or an anomaly a pvq node saw (docs/security.md).
# The first event of a (reporter, kind, source) is sent at once; later ones are counted and sent at most once
# a second with the running count, so a flood cannot flood this topic.

std_msgs/Header header         # stamp: the reporter's time (sim time) when it last saw one
string reporter                # the node that saw it, e.g. opf_dispatcher
string kind                    # e.g. telemetry_refused, command_refused, extra_writer, incompatible_writer
string source                  # what it concerns: an input (meter/bus4), a topic (/clock), a writer
string detail                  # the first occurrence in words
uint64 count                   # events of this reporter, kind and source so far
float64 first_s                # the reporter's time of the first one, s
