"""Progress of long runs on stderr: frames done/total, frames/s, ETA and a status (e.g. the
initialization: ``waiting: <why>`` / ``running``).

On a terminal it is a tqdm bar; otherwise (a log file, CI, a pipe) one line per 10 % of the
total, so logs stay short. ``quiet=True`` prints nothing. Reusable by any loop::

    with Progress(total=n, desc="render V1_01", unit="frame") as bar:
        for k in range(n):
            ...
            bar.update(1, status="running")
"""
import sys
import time

__all__ = ["Progress", "format_eta"]

# Non-terminal output: one line each time another PERCENT_STEP of the total is done.
PERCENT_STEP = 10


def format_eta(seconds):
    """``h:mm:ss`` / ``m:ss`` of a duration, ``?`` when unknown."""
    if seconds is None or not seconds == seconds or seconds < 0 or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Progress over ``total`` units (0 or None: unknown total, counts only).

    ``file``: default ``sys.stderr``; ``tty``: force the terminal / line mode (default: the
    file's ``isatty()``)."""

    def __init__(self, total, desc="", unit="frame", quiet=False, file=None, tty=None):
        self.total = int(total) if total else 0
        self.desc = desc
        self.unit = unit
        self.quiet = bool(quiet)
        self.file = sys.stderr if file is None else file
        self.n = 0
        self.status = ""
        self._t0 = time.perf_counter()
        self._next_pct = PERCENT_STEP
        self._bar = None
        self._closed = False
        if tty is None:
            isatty = getattr(self.file, "isatty", None)
            tty = bool(isatty and isatty())
        self.tty = tty
        if not self.quiet and self.tty:
            from tqdm import tqdm
            self._bar = tqdm(total=self.total or None, desc=desc, unit=unit, file=self.file,
                             dynamic_ncols=True, mininterval=0.5, leave=True)

    # ------------------------------------------------------------------ numbers
    def rate(self):
        dt = time.perf_counter() - self._t0
        return self.n / dt if dt > 0 else float("nan")

    def eta(self):
        r = self.rate()
        if not self.total or not r > 0:
            return None
        return max(0.0, (self.total - self.n) / r)

    def line(self):
        """The status line of the line mode."""
        done = f"{self.n}/{self.total}" if self.total else f"{self.n}"
        pct = f"{100.0 * self.n / self.total:3.0f}% " if self.total else ""
        r = self.rate()
        rate = f"{r:.1f} {self.unit}s/s" if r == r else f"? {self.unit}s/s"
        tail = f" | {self.status}" if self.status else ""
        head = f"{self.desc}: " if self.desc else ""
        return f"{head}{pct}({done} {self.unit}s) {rate}, ETA {format_eta(self.eta())}{tail}"

    # ------------------------------------------------------------------ updates
    def set_status(self, status):
        status = str(status or "")
        if status != self.status:
            self.status = status
            if self._bar is not None:
                self._bar.set_postfix_str(status, refresh=False)

    def update(self, n=1, status=None):
        if status is not None:
            self.set_status(status)
        self.n += int(n)
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.update(int(n))
            return
        if self.total:
            pct = 100.0 * self.n / self.total
            if pct + 1e-9 >= self._next_pct:
                while self._next_pct <= pct + 1e-9:
                    self._next_pct += PERCENT_STEP
                print(self.line(), file=self.file, flush=True)

    def close(self, status=None):
        if self._closed:
            return
        self._closed = True
        if status is not None:
            self.set_status(status)
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.close()
        elif not self.total or self.n < self.total:
            # the last 10 % line was not reached (stopped early, unknown total)
            print(self.line(), file=self.file, flush=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
