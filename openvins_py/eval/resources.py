"""Resource recorder (psutil): CPU %, memory % and thread count of running processes."""
from __future__ import annotations

import time

import psutil

RESOURCE_HEADER = ("# timestamp(s) summed_%CPU summed_%MEM summed_threads "
                   "[per process: %CPU %MEM threads]")


def _processes(pids, children):
    procs = []
    for pid in pids:
        try:
            p = psutil.Process(pid)
        except psutil.NoSuchProcess:
            raise ProcessLookupError(f"no process with pid {pid}")
        procs.append(p)
        if children:
            procs.extend(p.children(recursive=True))
    return procs


def record_resources(pids, out_path, rate_hz=10.0, duration=None, children=False,
                     on_sample=None) -> int:
    """Poll the processes ``pids`` until all have exited (or ``duration`` s passed) and write
    one line per sample to ``out_path``. Returns the number of samples written.

    100 % CPU is one fully used core (psutil's convention)."""
    pids = [int(p) for p in pids]
    procs = _processes(pids, children)
    for p in procs:
        try:
            p.cpu_percent(None)  # first call only primes the counter
        except psutil.Error:
            pass
    period = 1.0 / float(rate_hz)
    t_start = time.time()
    n = 0
    with open(out_path, "w", encoding="utf-8") as fh:
        fh.write(RESOURCE_HEADER + "\n")
        while True:
            time.sleep(period)
            now = time.time()
            if children:
                known = {p.pid for p in procs}
                for parent in list(procs):
                    try:
                        for c in parent.children(recursive=True):
                            if c.pid not in known:
                                c.cpu_percent(None)
                                procs.append(c)
                                known.add(c.pid)
                    except psutil.Error:
                        pass
            values = []
            alive = []
            for p in procs:
                try:
                    with p.oneshot():
                        if p.status() == psutil.STATUS_ZOMBIE:
                            raise psutil.NoSuchProcess(p.pid)
                        values.append((p.cpu_percent(None), p.memory_percent(),
                                       p.num_threads()))
                    alive.append(p)
                except psutil.Error:
                    continue
            procs = alive
            if not values:
                break
            cpu = sum(v[0] for v in values)
            mem = sum(v[1] for v in values)
            thr = sum(v[2] for v in values)
            parts = [f"{now:.6f}", f"{cpu:.3f}", f"{mem:.4f}", f"{thr:d}"]
            for v in values:
                parts += [f"{v[0]:.3f}", f"{v[1]:.4f}", f"{v[2]:d}"]
            fh.write(" ".join(parts) + "\n")
            fh.flush()
            n += 1
            if on_sample is not None:
                on_sample(now, cpu, mem, thr)
            if duration is not None and now - t_start >= duration:
                break
    return n
