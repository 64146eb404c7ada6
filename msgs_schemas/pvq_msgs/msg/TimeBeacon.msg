# The scenario clock's authenticated sim time, beside /clock (which stays for ROS tools), on the physics plane's
# /time_beacon. With a keystore every pvq node takes its sim time from these only: tagged with the clock's key,
# a sequence above the last one taken, a time not before it (docs/security.md, "Time beacon").

builtin_interfaces/Time clock
uint64 sequence          # +1 per beacon from 0 at the clock's start
uint8[] auth_tag         # HMAC-SHA256 (32 bytes) with the clock's beacon key
