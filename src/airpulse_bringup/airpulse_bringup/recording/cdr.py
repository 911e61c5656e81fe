"""CDR bytes of an rclpy message with every padding byte zero, for bags the project writes itself.

``rclpy.serialization.serialize_message`` (Fast CDR) leaves the alignment
padding as whatever its reused buffer held (e.g. ``b4 a8`` after the 10-byte
frame id ``base_link\\0`` of an ``Imu``), so two bags of the same messages
differ byte for byte and a reader that checks padding complains. The
recorder stores the publishers' bytes as they came; what we serialize
(``airpulse import-csv``, :meth:`BagWriter.write_message`) goes through
``mcap_ros2``'s CDR encoder with the ``ros2msg`` definition the bag carries,
which writes zero padding. The message is handed to it as plain values
(fixed arrays are numpy arrays in rclpy, which that encoder does not take).
"""

from __future__ import annotations

from functools import cache
from typing import Any

__all__ = ['serialize', 'type_name_of']


def type_name_of(msg: Any) -> str:
    """'pkg/msg/Type' of an rclpy message instance."""
    cls = type(msg)
    parts = cls.__module__.split('.')
    if len(parts) < 2 or parts[1] not in ('msg', 'srv', 'action'):
        raise TypeError(f'not a ROS message instance: {cls!r}')
    return f'{parts[0]}/{parts[1]}/{cls.__name__}'


@cache
def _encoder(type_name: str):
    from mcap_ros2._dynamic import serialize_dynamic

    from airpulse_bringup.recording.msgdefs import definition_text

    return serialize_dynamic(type_name, definition_text(type_name))[type_name]


def _plain(value: Any) -> Any:
    """A message as nested dicts and lists (what mcap_ros2's encoder reads field by field)."""
    fields = getattr(value, 'get_fields_and_field_types', None)
    if fields is not None:
        return {name: _plain(getattr(value, name)) for name in fields()}
    if isinstance(value, (str, bytes, bool, int, float)):
        return value
    if hasattr(value, 'tolist'):   # numpy array (fixed-size array field)
        return value.tolist()
    if isinstance(value, (list, tuple)) or hasattr(value, '__array__') or hasattr(value, 'typecode'):
        return [_plain(v) for v in value]
    return value


def serialize(msg: Any, type_name: str | None = None) -> bytes:
    """Little-endian CDR of ``msg`` (encapsulation header included), zero padding."""
    return bytes(_encoder(type_name or type_name_of(msg))(_plain(msg)))
