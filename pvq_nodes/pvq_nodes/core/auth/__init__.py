"""Authenticated commands and telemetry at the application layer, as DNP3 Secure Authentication does it,
without ROS.

The dispatcher tags each core command and setpoint with HMAC-SHA256 under the receiving device's key (a
session key of the run); the device verifies the core object it decoded and refuses what does not verify.
Each inverter and meter tags its telemetry with its monitoring key; the dispatcher verifies it (:mod:`.telemetry`).
:mod:`.keystore` holds the keys, :mod:`.tags` the canonical bytes and tags, :mod:`.signing` the signer and the
verifier. Design and byte layout: docs/msgpath.md and docs/architecture.md ("Authenticated commands").
"""

from .keystore import (ALGORITHM, CONTROLLER_PREFIX, KEY_BYTES, KEYSTORE_FORMAT, KEYSTORE_VERSION, MIN_KEY_BYTES, SESSION_DOMAIN,
                       SESSION_ID_HEX_DIGITS, SUBSTATION_DEVICE, Keystore, KeystoreError, UnknownDeviceError,
                       controller_device, create_keystore, device_names, inverter_device, load_keystore, meter_device, new_session_id,
                       open_keystore, parse_session_id, session_key)
from .signing import REASON_MISMATCH, REASON_MISMATCH_SESSION, REASON_NO_TAG, CommandSigner, CommandVerifier
from .telemetry import TelemetrySigner, TelemetryVerifier
from .tags import (COMMAND_FIELDS, SETPOINT_FIELDS, TAG_BYTES, command_bytes, command_fields, command_tag,
                   setpoint_bytes, setpoint_fields, setpoint_tag, verify_command, verify_setpoint)

__all__ = [
    "ALGORITHM", "COMMAND_FIELDS", "CONTROLLER_PREFIX", "KEYSTORE_FORMAT", "KEYSTORE_VERSION", "KEY_BYTES", "MIN_KEY_BYTES",
    "REASON_MISMATCH", "REASON_MISMATCH_SESSION", "REASON_NO_TAG", "SESSION_DOMAIN", "SESSION_ID_HEX_DIGITS",
    "SETPOINT_FIELDS", "SUBSTATION_DEVICE", "TAG_BYTES", "CommandSigner", "CommandVerifier", "Keystore",
    "TelemetrySigner", "TelemetryVerifier",
    "KeystoreError", "UnknownDeviceError", "command_bytes", "controller_device", "command_fields", "command_tag", "create_keystore",
    "device_names", "inverter_device", "load_keystore", "meter_device", "new_session_id", "open_keystore", "parse_session_id",
    "session_key", "setpoint_bytes", "setpoint_fields", "setpoint_tag", "verify_command", "verify_setpoint",
]
