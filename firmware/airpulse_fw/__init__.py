"""AirPulse board firmware (MicroPython on the ESP32-S3; the portable core also runs on CPython).

Portable core (imports only ``struct``, ``binascii`` and an injected clock):
:mod:`airpulse_fw.protocol` (the board side of docs/protocol.md),
:mod:`airpulse_fw.core` (the firmware behaviours), :mod:`airpulse_fw.crsf`
(the ELRS receiver's CRSF frames) and :mod:`airpulse_fw.config` (pin map,
rates, limits). Board-only: :mod:`airpulse_fw.drivers` (chips on ``machine``)
and :mod:`airpulse_fw.board` (the main loop). See firmware/README.md.
"""

VERSION = 'airpulse-fw-1.0'
