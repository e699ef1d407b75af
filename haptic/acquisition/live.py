"""The live view of an EP in the terminal (rich): PWM profile, joint angles, load, contact,
rates and a progress bar.

The control loop only swaps in a new :class:`~haptic.acquisition.recorder.Live` value; rich
renders it from its own refresh thread a few times a second, so drawing costs the loop
nothing but that assignment.
"""

from __future__ import annotations

from ..text import markup
from .profile import EpProfile
from .recorder import Live


class LiveView:
    def __init__(
        self, console, profile: EpProfile, title: str, *, rates_hz: dict[str, float]
    ) -> None:
        self.console = console
        self.profile = profile
        self.title = title
        self.rates_hz = rates_hz
        self.state = Live(duration_s=profile.duration_s)
        self._live = None

    def update(self, state: Live) -> None:
        self.state = state

    def __enter__(self) -> LiveView:
        from rich.live import Live as RichLive

        self._live = RichLive(self, console=self.console, refresh_per_second=5, transient=True)
        self._live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self._live is not None:
            self._live.__exit__(*exc)
            self._live = None

    def _profile_line(self, width: int = 40) -> str:
        """The PWM triangle as a sparkline with the current position marked."""
        bars = " ▁▂▃▄▅▆▇█"
        p = self.profile
        out = []
        here = int(self.state.t_rel_s / p.duration_s * (width - 1)) if p.duration_s else 0
        for i in range(width):
            v = p.pwm_at(i / (width - 1) * p.duration_s)
            ch = bars[int(round((v - 0) / max(p.pwm_max, 1e-9) * (len(bars) - 1)))]
            out.append(f"[bold yellow]{ch}[/]" if i == here else f"[cyan]{ch}[/]")
        return "".join(out)

    def _posterior_line(self, width: int = 30) -> str:
        """The fused posterior's top object now and its probability at each scoring so far
        (a sparkline, newest right), and the threshold that stops the squeeze."""
        s = self.state
        goal = s.stop_when_sure
        until = f"   stops at {goal * 100:.0f} %" if goal is not None and goal < 1 else ""
        if not s.top_history:
            return "waiting for the squeeze" + until
        bars = " ▁▂▃▄▅▆▇█"
        spark = "".join(bars[int(round(p * (len(bars) - 1)))] for p in s.top_history[-width:])
        return f"{markup(s.top_object)} {s.top_history[-1] * 100:5.1f} %   [cyan]{spark}[/]" + until

    def __rich__(self):
        from rich.console import Group
        from rich.progress_bar import ProgressBar
        from rich.table import Table

        s = self.state
        t = Table.grid(padding=(0, 2))
        t.add_column(style="bold")
        t.add_column()
        t.add_row(
            "EP",
            f"{s.phase:<8} {s.t_rel_s:5.1f} / {s.duration_s:.1f} s   PWM {s.pwm_frac * 100:5.1f} %",
        )
        t.add_row("profile", self._profile_line())
        t.add_row("theta_a (servo)", f"L {s.position_deg[0]:6.1f}  R {s.position_deg[1]:6.1f} deg")
        t.add_row("theta_2 (pot)", f"L {s.distal_deg[0]:6.1f}  R {s.distal_deg[1]:6.1f} deg")
        t.add_row("load", f"L {s.load_frac[0] * 100:5.1f}  R {s.load_frac[1] * 100:5.1f} %")
        t.add_row("contact", f"sum {s.tactile_sum:8.0f} raw   peak {s.tactile_peak:3d}")
        r = self.rates_hz
        streams = s.stream_hz or {"ADC": s.adc_hz, "Tekscan": s.tekscan_hz}
        asked = {"ADC": r.get("adc", 0)}
        parts = [
            f"{label} {hz:5.1f}" + (f"/{asked[label]:g}" if label in asked else "")
            for label, hz in streams.items()
        ]
        t.add_row(
            "rates",
            f"control {s.control_hz:5.1f}/{r.get('control', 0):g} Hz   servo {s.servo_hz:5.1f}   "
            + "   ".join(parts)
            + f" Hz   late steps {s.late_steps}",
        )
        if s.stop_when_sure is not None or s.top_object:
            t.add_row("posterior", self._posterior_line())
        frac = s.t_rel_s / s.duration_s if s.duration_s else 0.0
        return Group(
            f"[bold]{markup(self.title)}[/]",
            t,
            ProgressBar(total=1.0, completed=min(1.0, frac), width=60),
        )
