"""The memory benchmark measures real processes: summed Pss, not only summed RSS, from /proc.

A parent touches a 96 MB numpy array and forks two children that share it copy-on-write. Each of
the three maps the array resident, so the tree's summed RSS counts it three times; Pss splits
each shared page between the three, so the summed Pss counts it about once.
"""

from __future__ import annotations

import subprocess
import sys
import threading

import pytest

from benchmarks.memory import REPORT_COLUMNS, process_tree, report_header, report_row, sample_tree, watch

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/PID/smaps_rollup")

ARRAY_MB = 96
# The parent prints its pid and its children's, then holds until its stdin closes; the children
# only wait, never touching the array, so its pages stay shared.
FORKING = f"""
import os, sys
import numpy as np
array = np.ones({ARRAY_MB} * 2**20 // 8)
kids = []
for _ in range(2):
    pid = os.fork()
    if pid == 0:
        sys.stdin.read()
        os._exit(0)
    kids.append(pid)
print(os.getpid(), *kids, flush=True)
sys.stdin.read()
for kid in kids:
    os.waitpid(kid, 0)
"""


def start_forking_tree() -> tuple[subprocess.Popen, list[int]]:
    proc = subprocess.Popen([sys.executable, "-c", FORKING], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    pids = [int(p) for p in proc.stdout.readline().split()]
    return proc, pids


def stop(proc: subprocess.Popen) -> None:
    proc.stdin.close()
    proc.wait(timeout=10)


def test_summed_pss_of_a_copy_on_write_tree_is_about_a_third_of_its_summed_rss():
    proc, pids = start_forking_tree()
    try:
        assert pids[0] == proc.pid
        # The tree is found from /proc alone and is exactly the processes that said they exist.
        assert sorted(process_tree(proc.pid)) == sorted(pids)
        sample = sample_tree(proc.pid)
    finally:
        stop(proc)
    assert sorted(sample.pids) == sorted(pids)
    # Each of the three holds the array resident: RSS counts it three times...
    assert sample.rss_mb > 3 * ARRAY_MB
    # ...Pss about once (plus the interpreters' own private pages).
    assert ARRAY_MB < sample.pss_mb < 1.6 * ARRAY_MB
    assert sample.pss_mb < 0.55 * sample.rss_mb
    # The driver (the parent) shares the array with two children: a third of it in its Pss.
    assert sample.driver_rss_mb > ARRAY_MB
    assert sample.driver_pss_mb < 0.6 * sample.driver_rss_mb


def test_a_process_that_has_exited_reads_as_no_memory():
    proc, _ = start_forking_tree()
    stop(proc)
    sample = sample_tree(proc.pid)
    assert sample.pids == (proc.pid,) and sample.rss_mb == sample.pss_mb == 0


def test_the_benchmark_report_names_rss_and_pss_from_a_watched_run():
    proc, pids = start_forking_tree()
    # Watch the live tree for a while, then let it end; watch returns when it has exited.
    threading.Timer(0.8, proc.stdin.close).start()
    peaks = watch(proc, interval_s=0.05)
    assert peaks.samples >= 3 and set(pids) <= peaks.pids_seen and peaks.max_processes == 3
    assert peaks.rss_mb > 3 * ARRAY_MB and ARRAY_MB < peaks.pss_mb < 0.55 * peaks.rss_mb
    assert peaks.wall_s >= 0.7

    header, row = report_header(), report_row(50, 2, peaks, 15.0)
    names = header.splitlines()[0]
    assert "peak summed RSS, whole tree (MB)" in names and "peak summed Pss, whole tree (MB)" in names
    assert "peak RSS, driver (MB)" in names and "peak Pss, driver (MB)" in names
    cells = dict(zip(REPORT_COLUMNS, (c.strip() for c in row.strip("|").split("|")), strict=True))
    assert cells["peak summed RSS, whole tree (MB)"] == f"{peaks.rss_mb:.0f}"
    assert cells["peak summed Pss, whole tree (MB)"] == f"{peaks.pss_mb:.0f}"
    assert cells["peak Pss, driver (MB)"] == f"{peaks.driver_pss_mb:.0f}"
    assert cells["scenes"] == "50" and cells["workers"] == "2"
