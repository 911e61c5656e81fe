"""Distinctive sample values for every airpulse_msgs type (shared by tests)."""

from __future__ import annotations

import math

MSG_TYPES = [
    'Modulation', 'CpgState', 'ServoCommand', 'AttitudeEstimate', 'AttitudeSetpoint',
    'ControllerStatus', 'LinkStatus', 'PowerStatus', 'RcStatus', 'SimGroundTruth',
]


def msg_class(name: str):
    import airpulse_msgs.msg as m

    return getattr(m, name)


def sample(name: str, seq: int = 0):
    """A message of type ``name`` with every numeric field set to a value
    derived from its position and ``seq``, strings and bools set too."""
    import numpy as np

    cls = msg_class(name)
    msg = cls()
    msg.header.frame_id = f'{name}-{seq}'
    msg.header.stamp.sec = 1000 + seq
    msg.header.stamp.nanosec = 123456
    for i, (field, typ) in enumerate(cls.get_fields_and_field_types().items()):
        value = _value(typ, i, seq)
        if value is None:
            continue
        current = getattr(msg, field)
        if isinstance(current, np.ndarray):
            value = np.array(value, dtype=current.dtype)
        setattr(msg, field, value)
    return msg


def _value(typ: str, i: int, seq: int):
    base = (i + 1) + 0.25 * seq
    if typ in ('double', 'float'):
        return base * (math.pi / 10)
    if typ == 'boolean':
        return (i + seq) % 2 == 1
    if typ in ('uint8', 'uint16', 'uint32', 'uint64', 'int32', 'int64'):
        return (i + 1 + seq) % 200
    if typ == 'string':
        return f'field{i}-{seq}'
    if typ.startswith('double[') or typ.startswith('float['):
        n = int(typ[typ.index('[') + 1:-1])
        return [base + k for k in range(n)]
    if typ.startswith('uint16['):
        n = int(typ[typ.index('[') + 1:-1])
        return [1400 + 10 * k + seq for k in range(n)]
    if typ == 'sequence<uint16>':
        return [1000 + k + seq for k in range(8)]
    return None  # nested messages keep their defaults (header set above)


def fields_equal(a, b) -> bool:
    import numpy as np

    for field in type(a).get_fields_and_field_types():
        va, vb = getattr(a, field), getattr(b, field)
        if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
            if not np.array_equal(np.asarray(va), np.asarray(vb)):
                return False
        elif hasattr(va, 'get_fields_and_field_types'):
            if not fields_equal(va, vb):
                return False
        elif va != vb:
            return False
    return True
