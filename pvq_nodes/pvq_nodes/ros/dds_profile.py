"""The Fast DDS participant profile every pvq process starts with (``data/dds/pvq_participant.xml``).

Fast DDS reads ``FASTDDS_DEFAULT_PROFILES_FILE`` once, when the process creates its first participant, so
:func:`use_pvq_profile` must run before the first ``rclpy.init``. A profile file the user named in that
variable is kept: pvq never replaces a deployment's own DDS configuration. Imports no rclpy.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping

PROFILES_FILE_VAR = "FASTDDS_DEFAULT_PROFILES_FILE"
PROFILE_PATH = Path(__file__).resolve().parent.parent / "data" / "dds" / "pvq_participant.xml"


def use_pvq_profile(environ: MutableMapping[str, str] | None = None) -> str:
    """Name pvq's profile in ``environ`` (default: this process' environment) unless one is named already.

    Returns the profile file in force. ``os.environ`` is what Fast DDS reads (``getenv``) when this process
    creates its first participant; a mapping that is passed is the environment of processes still to start.
    """
    env = os.environ if environ is None else environ
    current = env.get(PROFILES_FILE_VAR)
    if current:
        return current
    env[PROFILES_FILE_VAR] = str(PROFILE_PATH)
    return str(PROFILE_PATH)
