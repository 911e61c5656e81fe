"""Chip drivers of the AirPulse board. Each takes its bus objects (``machine.SPI`` + CS ``Pin``,
``machine.I2C``, ``machine.PWM``), so the tests drive them against register-level fakes of the
chips (firmware/tests/fakes) with a fake ``machine`` module."""
