"""Board TEXT before logging: escaping of forged log lines and the per-severity rate limit."""

from __future__ import annotations

import pytest

from airpulse_bridge.link.board_text import TextThrottle, sanitize, severity


@pytest.mark.parametrize('text,expected', [
    ('IMU ready: ICM-42688-P', 'IMU ready: ICM-42688-P'),
    ('servo rail 6.9 V < 7.5 V \u26a0', 'servo rail 6.9 V < 7.5 V \u26a0'),  # printable non-ASCII kept
    ('a\nb', r'a\nb'),
    ('a\r\n[FATAL] forged', r'a\r\n[FATAL] forged'),
    ('\x1b[2J\x1b[31mred\x1b[0m', r'\x1b[2J\x1b[31mred\x1b[0m'),
    ('\x9b31m', r'\x9b31m'),                      # C1 CSI
    ('tab\there\x00\x7f', r'tab\there\x00\x7f'),
    ('ltr \u202eevil', r'ltr \u202eevil'),        # bidi override
    ('line\u2028sep', r'line\u2028sep'),
])
def test_sanitize_escapes_every_non_printable_character(text, expected):
    out = sanitize(text)
    assert out == expected
    assert out.isprintable()


def test_severity_classes():
    assert [severity(x) for x in (0, 10, 19, 20, 30, 40, 50, 255)] == [
        'debug', 'debug', 'debug', 'info', 'warn', 'error', 'fatal', 'fatal']


def test_throttle_caps_each_severity_and_counts_the_rest():
    th = TextThrottle(rate=10.0, burst=5)
    # 1000 FATAL lines within one second, plus one INFO line every 0.1 s
    admitted_fatal = admitted_info = 0
    for i in range(1000):
        t = i * 1e-3
        admitted_fatal += th.admit(50, t)
        if i % 100 == 0:
            admitted_info += th.admit(20, t)
    # burst + 10/s over ~1 s
    assert 5 + 9 <= admitted_fatal <= 5 + 10 + 1
    assert admitted_info == 10
    assert th.take_suppressed() == {'fatal': 1000 - admitted_fatal}
    assert th.take_suppressed() == {}
    assert th.suppressed_total == 1000 - admitted_fatal
    # after a quiet second the burst is back
    assert all(th.admit(50, 3.0 + k * 1e-6) for k in range(5))
    assert not th.admit(50, 3.0 + 6e-6)


def test_throttle_survives_a_clock_that_goes_backwards():
    th = TextThrottle(rate=1.0, burst=1)
    assert th.admit(40, 10.0)
    assert not th.admit(40, 5.0)  # no tokens minted by going back
    assert not th.admit(40, 10.5)
    assert th.admit(40, 11.0)


def test_throttle_parameters_checked():
    with pytest.raises(ValueError):
        TextThrottle(rate=0.0)
    with pytest.raises(ValueError):
        TextThrottle(burst=0)
