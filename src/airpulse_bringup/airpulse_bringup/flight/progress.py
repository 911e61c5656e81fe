"""The live progress line of a flight (rich on a terminal, plain lines otherwise)."""

from __future__ import annotations

import math


class Progress:
    """A live progress line while the robot flies (rich on a terminal, plain lines otherwise)."""

    def __init__(self, duration: float):
        from rich.console import Console

        self.duration = duration
        self.console = Console()
        self.live = None
        self._last_plain = 0.0
        if self.console.is_terminal:
            from rich.live import Live

            self.live = Live(console=self.console, refresh_per_second=5, transient=False)
            self.live.start()

    def update(self, t: float, director) -> None:
        def deg(x):
            return f'{math.degrees(x):6.1f}' if x is not None and math.isfinite(x) else '   n/a'

        director.sample()
        st, link, pw, mod = director.status, director.link, director.power, director.modulation
        text = (f't {t:5.1f}/{self.duration:.0f} s | pitch ref {deg(st.pitch_reference if st else None)}'
                f' slow {deg(st.pitch_feedback if st else None)} deg'
                f' | yaw ref {deg(st.yaw_reference if st else None)}'
                f' yaw {deg(st.yaw_feedback if st else None)}'
                f' | delta_s {deg(mod.delta_s if mod else None)} A_s {mod.a_s if mod else 0:+.2f}'
                f' | link {link.rx_frame_rate if link else 0:5.0f} fr/s crc {link.crc_errors if link else 0}'
                f' | {pw.power if pw else 0:4.1f} W'
                + (' | FAILSAFE ' + st.failsafe_reason if st and st.failsafe else ''))
        if self.live is not None:
            self.live.update(text)
        elif t - self._last_plain >= 2.0:
            self._last_plain = t
            print(text, flush=True)

    def close(self):
        if self.live is not None:
            self.live.stop()
