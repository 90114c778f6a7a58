"""The progress line of a long command on stderr (a scene run, a campaign, the calibration rigs)."""

from __future__ import annotations

import sys
import time

from tqdm import tqdm

BAR_FORMAT = "{desc} {percentage:3.0f}%|{bar:25}| {elapsed} elapsed, {remaining} left{postfix}"
"""The progress line: label, percentage, bar, time so far and left, then "kernels ready after N s"."""


class Progress:
    """Progress of a long command on stderr, drawn by tqdm; silent when ``enabled`` is False.

    Warp compiles a kernel module at its first launch (seconds to minutes, cached on disk afterwards), so the
    first interval of a run is mostly compiling: until the first call the line reads "compiling kernels", and
    the bar that follows starts its clock then, so its rate and time left count only simulation.
    ``progress(fraction)`` with fraction in [0, 1]; :meth:`close` ends the line (also done at 1)."""

    def __init__(self, label: str, enabled: bool = True):
        self.label, self.enabled, self.stream = label, enabled, sys.stderr
        self.t0 = time.perf_counter()
        self.compile_s: float | None = None
        """Wall time until the first call [s]: kernel compilation and the first interval."""
        self.bar = None
        self._logged = -1
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        if enabled:
            self.stream.write(f"{label}: compiling kernels (first use of each; cached afterwards) ...\n")
            self.stream.flush()

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        pct = int(100 * min(max(fraction, 0.0), 1.0))
        first = self.compile_s is None
        if first:
            self.compile_s = time.perf_counter() - self.t0
            self.start_pct, self.t1 = pct, time.perf_counter()
        postfix = f"kernels ready after {self.compile_s:.1f} s"
        if not self.tty:  # a log file: one plain line every 10 %, formatted as tqdm formats its bar
            if first or pct // 10 > self._logged // 10:
                self._logged = pct
                self.stream.write(tqdm.format_meter(pct, 100, time.perf_counter() - self.t1, ncols=100,
                                                    prefix=self.label, initial=self.start_pct, postfix=postfix,
                                                    bar_format=BAR_FORMAT) + "\n")
                self.stream.flush()
            return
        if self.bar is None:
            self.bar = tqdm(total=100, initial=pct, desc=self.label, file=self.stream, dynamic_ncols=True,
                            mininterval=0.2, bar_format=BAR_FORMAT)
            self.bar.set_postfix_str(postfix)
        elif pct > self.bar.n:
            self.bar.update(pct - self.bar.n)
        if pct >= 100:
            self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
