"""Wing servo PWM (``machine.PWM``): a pulse width [us] at 50..330 Hz.

ESP32 LEDC PWM through MicroPython's ``machine.PWM`` (``duty_ns``). Pulses
are clamped to the board's hard limits (config.PULSE_LIMITS_US) whatever
the caller asks, and never longer than the PWM period.
"""


class ServoError(Exception):
    pass


class Servo:
    def __init__(self, pwm_factory, pin, freq_hz=330, limits_us=(500, 2500), initial_us=1500):
        if not 50 <= freq_hz <= 330:
            raise ServoError('servo PWM frequency %r Hz outside 50..330 Hz' % (freq_hz,))
        period_us = 1000000 // freq_hz
        lo, hi = limits_us
        if hi >= period_us:
            raise ServoError('pulse limit %d us does not fit the %d us period at %d Hz' % (hi, period_us, freq_hz))
        self.lo = lo
        self.hi = hi
        self.freq_hz = freq_hz
        self.pwm = pwm_factory(pin, freq=freq_hz, duty_ns=self._ns(initial_us))
        self.pulse_us = self.clamp(initial_us)

    def clamp(self, us):
        return self.lo if us < self.lo else (self.hi if us > self.hi else us)

    def _ns(self, us):
        return int(self.clamp(us) * 1000)

    def write_us(self, us):
        us = self.clamp(us)
        if us != self.pulse_us:
            self.pwm.duty_ns(int(us * 1000))
            self.pulse_us = us
