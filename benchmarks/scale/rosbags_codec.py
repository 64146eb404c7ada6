"""rosbags' CDR serialiser behind the interface of :class:`pvq_nodes.ros.cdr.MessageCodec`: its peer.

``decode(bytes)``, ``new()`` and ``encode(msg) -> bytes`` as the codec's, through a rosbags typestore's
``deserialize_cdr`` / ``serialize_cdr`` (the typestore of :func:`pvq_nodes.ros.bag.make_typestore`: every
pvq_msgs type registered from its .msg text); a message that does not decode raises ``CdrError``.
"""

from __future__ import annotations

from typing import Any


class RosbagsCodec:
    """Encode and decode one message type (a rosidl-generated class) with rosbags."""

    _STORE: Any = None

    def __init__(self, msg_type: Any) -> None:
        from rclpy.serialization import serialize_message
        from rosbags.serde import SerdeError

        from pvq_nodes.ros.bag import make_typestore

        if RosbagsCodec._STORE is None:
            RosbagsCodec._STORE = make_typestore()
        self.msg_type = msg_type
        self.type_name = f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"
        self._store = RosbagsCodec._STORE
        self._serde_error = SerdeError
        self._default = serialize_message(msg_type())
        default = self._store.deserialize_cdr(self._default, self.type_name)  # a type rosbags does not know: fail now
        #: the numeric sequence fields (numpy arrays in rosbags' messages) and their dtypes
        self._arrays = [(name, value.dtype) for name, value in vars(default).items() if hasattr(value, "dtype")]

    def decode(self, data: bytes) -> Any:
        """The message as rosbags' dataclass (the field names of the message).

        :raises CdrError: the bytes are not a message of this type."""
        from pvq_nodes.ros.cdr import CdrError

        try:
            return self._store.deserialize_cdr(data, self.type_name)
        except self._serde_error as exc:
            raise CdrError(f"{self.type_name}: {exc}") from None

    def new(self) -> Any:
        """A message of this type with every field at its default, as rosbags' dataclass."""
        return self._store.deserialize_cdr(self._default, self.type_name)

    def encode(self, msg: Any) -> bytes:
        """``msg`` (rosbags' dataclass, or anything with the message's attributes) as serialized CDR; a numeric
        sequence given as bytes or a list (an ``auth_tag`` signed in place) is made the numpy array rosbags
        writes, on ``msg``."""
        import numpy as np

        for name, dtype in self._arrays:
            value = getattr(msg, name)
            if not isinstance(value, np.ndarray):
                setattr(msg, name, np.frombuffer(value, dtype=dtype) if isinstance(value, (bytes, bytearray))
                        else np.asarray(value, dtype=dtype))
        return bytes(self._store.serialize_cdr(msg, self.type_name, little_endian=True))


_CODECS: dict[Any, RosbagsCodec] = {}


def rosbags_codec_for(msg_type: Any) -> RosbagsCodec:
    """The (cached) rosbags codec of ``msg_type`` (the signature of :func:`pvq_nodes.ros.cdr.codec_for`)."""
    if msg_type not in _CODECS:
        _CODECS[msg_type] = RosbagsCodec(msg_type)
    return _CODECS[msg_type]
