"""Memory of a process tree from /proc: summed RSS and summed proportional set size (Pss).

RSS counts every resident page a process maps, so a page shared by the driver and its workers
(the interpreter, numpy and torch libraries, copy-on-write memory) is counted once per process
and the tree's summed RSS overstates what the run costs the machine. Pss divides each shared
page between the processes that map it, so the tree's summed Pss is the memory the run actually
holds. Both come from one read of ``/proc/PID/smaps_rollup`` per process (Linux 4.14+).

Used by ``benchmarks/bench_memory.py``; kept importable so a test can measure real processes.
"""

from __future__ import annotations

import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

PROC = Path("/proc")


def children(pid: int) -> list[int]:
    """Direct children of ``pid``, over all its threads; empty when it has exited."""
    out: list[int] = []
    try:
        for task in (PROC / str(pid) / "task").iterdir():
            # A child belongs to the thread that forked it, so every thread's list is read.
            out += [int(child) for child in (task / "children").read_text().split()]
    except (FileNotFoundError, ProcessLookupError):
        pass
    return out


def process_tree(pid: int) -> list[int]:
    """``pid`` followed by all its descendants, depth first."""
    pids, stack = [], [pid]
    while stack:
        current = stack.pop()
        pids.append(current)
        stack += children(current)
    return pids


def rss_pss_kb(pid: int) -> tuple[int, int]:
    """(Rss, Pss) of one process in kB from ``/proc/PID/smaps_rollup``; (0, 0) once it has exited."""
    try:
        text = (PROC / str(pid) / "smaps_rollup").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return 0, 0
    fields = {}
    for line in text.splitlines()[1:]:  # the first line is the "[rollup]" address range
        name, _, rest = line.partition(":")
        fields[name] = int(rest.split()[0])
    return fields.get("Rss", 0), fields.get("Pss", 0)


@dataclass(frozen=True)
class TreeSample:
    """One reading of a process tree, in MB (2**20 bytes)."""

    pids: tuple[int, ...]
    rss_mb: float  # summed over the tree: shared pages counted once per process
    pss_mb: float  # summed over the tree: shared pages split between their processes
    driver_rss_mb: float
    driver_pss_mb: float


def sample_tree(pid: int) -> TreeSample:
    """Read RSS and Pss of ``pid`` and every descendant now."""
    pids = process_tree(pid)
    readings = [rss_pss_kb(p) for p in pids]
    return TreeSample(
        pids=tuple(pids),
        rss_mb=sum(rss for rss, _ in readings) / 1024,
        pss_mb=sum(pss for _, pss in readings) / 1024,
        driver_rss_mb=readings[0][0] / 1024,
        driver_pss_mb=readings[0][1] / 1024,
    )


@dataclass
class Peaks:
    """Peaks over a run of samples; each figure is the peak of its own series.

    The tree figures are the peak of the per-sample sum, not the sum of per-process peaks:
    workers need not peak at the same moment.
    """

    rss_mb: float = 0.0
    pss_mb: float = 0.0
    driver_rss_mb: float = 0.0
    driver_pss_mb: float = 0.0
    max_processes: int = 0
    samples: int = 0
    pids_seen: set[int] = field(default_factory=set)
    wall_s: float = 0.0

    def add(self, sample: TreeSample) -> None:
        """Fold one sample into the peaks."""
        self.rss_mb = max(self.rss_mb, sample.rss_mb)
        self.pss_mb = max(self.pss_mb, sample.pss_mb)
        self.driver_rss_mb = max(self.driver_rss_mb, sample.driver_rss_mb)
        self.driver_pss_mb = max(self.driver_pss_mb, sample.driver_pss_mb)
        self.max_processes = max(self.max_processes, len(sample.pids))
        self.pids_seen.update(sample.pids)
        self.samples += 1


def watch(proc: subprocess.Popen, interval_s: float = 0.25) -> Peaks:
    """Sample ``proc``'s tree every ``interval_s`` until it exits; return the peaks and wall time."""
    peaks, start = Peaks(), time.perf_counter()
    while proc.poll() is None:
        sample = sample_tree(proc.pid)
        # A sample taken while the driver was exiting reads as zero: it is no reading at all.
        if sample.driver_rss_mb > 0:
            peaks.add(sample)
        time.sleep(interval_s)
    proc.wait()
    peaks.wall_s = time.perf_counter() - start
    return peaks


REPORT_COLUMNS = (
    "scenes",
    "workers",
    "wall s",
    "peak summed RSS, whole tree (MB)",
    "peak summed Pss, whole tree (MB)",
    "peak RSS, driver (MB)",
    "peak Pss, driver (MB)",
    "processes",
    "recordings MB",
)


def report_header() -> str:
    """The markdown table header of the memory report, naming RSS and Pss apart."""
    return "| " + " | ".join(REPORT_COLUMNS) + " |\n|" + "---|" * len(REPORT_COLUMNS)


def report_row(scenes: int, workers: int, peaks: Peaks, recordings_mb: float) -> str:
    """One markdown row of the memory report, in the order of ``REPORT_COLUMNS``."""
    cells = [
        str(scenes),
        str(workers),
        f"{peaks.wall_s:.0f}",
        f"{peaks.rss_mb:.0f}",
        f"{peaks.pss_mb:.0f}",
        f"{peaks.driver_rss_mb:.0f}",
        f"{peaks.driver_pss_mb:.0f}",
        str(peaks.max_processes),
        f"{recordings_mb:.0f}",
    ]
    return "| " + " | ".join(cells) + " |"
