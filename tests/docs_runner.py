"""Runs the python blocks of several documentation pages, each page in a fresh process (for tests/test_docs.py).

``python -c "$(cat tests/docs_runner.py)" SPEC.json``. The heavy third-party modules (scipy,
highway-env, ...; SPEC's ``preload``) are imported once, here, and every page then runs
in a process forked from this one: as fresh as its own interpreter (no module of the project
imported yet, nothing left by another page), without paying those imports again. Only
third-party modules are preloaded: a project module imported here could hide a page's missing
``import`` (an environment registered by another page's import, say).

SPEC holds ``timeout_s``, ``preload``, ``jobs`` and ``pages``, each with ``id`` (the page's path, as
tracebacks name it), ``source`` (its text), ``blocks`` (``[line, code]``, the 1-based line of
each opening fence), ``work`` (a folder to create and run in), ``env`` (what to set in
``os.environ``), ``output`` (a file for what the blocks print, stdout and stderr together) and
``result``. The pages run ``jobs`` at a time, in SPEC's order; each page's blocks run in order
in one fresh namespace. A block that raises ends its page, never the run: ``result`` gets ``{"ok", "line",
"error", "seconds", "cpu_seconds"}`` as JSON, ``line`` being the failing block's fence and
``error`` the traceback, whose frames name the page and its line with the source shown. A page
still running after ``timeout_s`` is interrupted where it is (SIGALRM, for that traceback), and
killed a little later if that did not end it; a page whose process dies (a crash, a kill) gets
a result saying how.
"""

from __future__ import annotations

import importlib
import json
import linecache
import os
import resource
import signal
import sys
import time
import traceback

KILL_GRACE_S = 30  # after the SIGALRM, before the page's process is killed


class PageTimeout(BaseException):  # not an Exception: a block's `except Exception` cannot swallow it
    """The page's blocks ran past the time limit."""


def _run_blocks(page: dict, timeout_s: int) -> dict:
    """In the page's process: run its blocks; what happened."""
    name = page["id"]
    # tracebacks show the block's source: the page itself, its lines being the compiled code's
    linecache.cache[name] = (len(page["source"]), None, page["source"].splitlines(keepends=True), name)
    os.environ.update(page["env"])
    sys.argv[:] = ["-c"]  # as `python -c` leaves it
    os.makedirs(page["work"])
    os.chdir(page["work"])
    namespace = {"__name__": "__main__"}
    result = {"ok": True, "line": None, "error": None}

    def _alarm(signum, frame):
        raise PageTimeout(f"{name}: the python blocks ran past {timeout_s} s")

    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(timeout_s)
    try:
        for line, code in page["blocks"]:
            result["line"] = line
            # padded with newlines, so that the code's line numbers are the page's
            exec(compile("\n" * line + code, name, "exec"), namespace)
    except SystemExit as stop:  # as the page's own interpreter would: exit 0 ends the page, passing
        if stop.code not in (None, 0):
            result.update(ok=False, error=_traceback())
    except BaseException:
        result.update(ok=False, error=_traceback())
    finally:
        signal.alarm(0)
    return result


def _traceback() -> str:
    """The exception being handled, from the block's frame on (this runner's frame left out)."""
    kind, error, tb = sys.exc_info()
    return "".join(traceback.format_exception(kind, error, tb.tb_next or tb))


def _write(path: str, result: dict) -> None:
    with open(path + ".part", "w", encoding="utf-8") as f:
        json.dump(result, f)
    os.replace(path + ".part", path)


def _child(page: dict, timeout_s: int) -> None:
    """The forked process of one page: never returns."""
    code = 1
    try:
        fd = os.open(page["output"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)  # sys.stdout, sys.stderr and any child process of the blocks
        os.dup2(fd, 2)
        os.close(fd)
        start, cpu = time.perf_counter(), time.process_time()
        result = _run_blocks(page, timeout_s)
        result["seconds"] = round(time.perf_counter() - start, 2)
        result["cpu_seconds"] = round(time.process_time() - cpu, 2)
        sys.stdout.flush()
        sys.stderr.flush()
        _write(page["result"], result)
        code = 0
    except BaseException:
        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)  # not the parent's loop, nor its exit handlers


class _Page:
    """One page's forked process, from its start to its result."""

    def __init__(self, page: dict, timeout_s: int) -> None:
        self.page = page
        sys.stdout.flush()
        sys.stderr.flush()
        self.start = time.perf_counter()
        self.deadline = time.monotonic() + timeout_s + KILL_GRACE_S
        self.pid = os.fork()
        if self.pid == 0:
            _child(page, timeout_s)

    def result(self) -> dict | None:
        """The page's result once its process has ended (killed past its deadline), else None."""
        done, status, usage = os.wait4(self.pid, os.WNOHANG)
        if not done:
            if time.monotonic() < self.deadline:
                return None
            os.kill(self.pid, signal.SIGKILL)
            _, status, usage = os.wait4(self.pid, 0)
        page = self.page
        if os.path.exists(page["result"]):
            with open(page["result"], encoding="utf-8") as f:
                return json.load(f)
        if os.WIFSIGNALED(status):
            why = f"was killed by signal {os.WTERMSIG(status)} ({signal.Signals(os.WTERMSIG(status)).name})"
        else:
            why = f"exited {os.WEXITSTATUS(status)}"
        result = {
            "ok": False,
            "line": None,
            "error": f"the process running {page['id']}'s python blocks {why} before writing its result",
            "seconds": round(time.perf_counter() - self.start, 2),
            "cpu_seconds": round(usage.ru_utime + usage.ru_stime, 2),
        }
        _write(page["result"], result)
        return result


def main(spec_path: str) -> None:
    with open(spec_path, encoding="utf-8") as f:
        spec = json.load(f)
    start = time.process_time()
    for module in spec["preload"]:
        try:
            importlib.import_module(module)
        except Exception as error:  # the page that needs it will say so itself
            print(f"preload {module}: {type(error).__name__}: {error}", file=sys.stderr, flush=True)
    print(f"preloaded {len(spec['preload'])} modules in {time.process_time() - start:.2f} s CPU", flush=True)
    waiting, running = list(spec["pages"]), []
    while waiting or running:
        while waiting and len(running) < spec["jobs"]:
            running.append(_Page(waiting.pop(0), spec["timeout_s"]))
        for page in list(running):
            result = page.result()
            if result is not None:
                running.remove(page)
                state = "ok" if result["ok"] else "FAILED"
                took = f"{result['seconds']} s ({result['cpu_seconds']} s CPU)"
                print(f"{page.page['id']}: {state} in {took}", flush=True)
        time.sleep(0.05)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(f"pages: {children.ru_utime + children.ru_stime:.2f} s CPU", flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
