"""Worker processes: the local backend's pool, and what each Ray actor hosts.

Workers are forked from one server process per supervisor (multiprocessing's ``forkserver``),
which imported the worker's modules once when it started (:data:`PRELOAD`, and torch if the
supervisor had imported it): a worker then starts in milliseconds rather than importing numpy,
scipy, highway-env and torch afresh (seconds per worker on 2 cores), which a leaderboard's cells
or a test session would otherwise pay once per worker. The server is forked, never the
supervisor: it has run no thread (no OpenMP or BLAS pool), which is what makes a fork after
torch unsafe. It starts with BLAS pinned to one thread (:data:`SERVER_ENV`): numpy's BLAS reads
its thread count once, at import; torch's threads are set per worker. Each worker takes the
supervisor's environment as it was when the worker started (the server's is that of its own
start), and, as spawned processes do, its ``sys.path`` and working directory.

Each worker has three channels to whoever supervises it:

- a pipe for tasks and results: it sends ``("row", row)`` as each scene finishes and
  ``("done", None)`` after each chunk;
- its stdout and stderr, file descriptors 1 and 2 (so C code and subprocesses too), as one pipe
  the supervisor copies to the run's ``agents.log`` and to its own stderr: whatever an agent
  prints never reaches the run's stdout, and it survives the worker's death (the kernel holds
  what was written until the supervisor reads it), so a dead worker's last words name the cause;
- the deadline of the agent call in progress (``act``, ``act_batch``, ``reset``), in shared
  memory: the supervisor ends a worker still inside a call :data:`DEADLINE_GRACE_S` past it,
  which no agent can catch or block.

A lost worker (dead, or ended) is replaced; its unfinished scenes are retried alone, and a scene
lost alone becomes ``sim_error`` (died twice) or ``timeout`` (overstayed alone).

GPUs (local backend): when the agent asks for one (its ``device`` option, given or default, is
``auto`` or ``cuda``; ``cuda:N`` picks a GPU itself and is left alone) and the driver sees GPUs,
worker k gets the k-th visible GPU (mod their count) as its only ``CUDA_VISIBLE_DEVICES``; a
replacement keeps its slot's GPU. The driver finds the GPUs without importing torch:
``CUDA_VISIBLE_DEVICES`` if it is set (its entries, indices or UUIDs, are handed on as they are;
empty or ``-1`` means none), else ``nvidia-smi -L`` if it is on ``PATH``, else none. A Ray
actor's worker is not placed here: Ray sets the actor's ``CUDA_VISIBLE_DEVICES`` from
``--gpus-per-worker`` and its worker process inherits it.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import itertools
import multiprocessing
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from metis_eval.rollout.acting import supervise
from metis_eval.runs.chunks import RunIdentity, Sink, Task, environment, lost_rows, retry, run_chunk, start_worker
from metis_eval.runs.config import Execution
from metis_eval.runs.store import SceneRow

POLL_S = 0.2  # how often a supervisor looks at its workers' agent-call deadlines
DEADLINE_GRACE_S = 1.0  # past the deadline a cooperative agent has had its SIGALRM: end the worker
AGENT_LOG = "agents.log"
TAIL_LINES = 20  # what a supervisor keeps of each worker's output, to name why it died
GPU_DEVICES = ("auto", "cuda")  # agent ``device`` values that place workers on GPUs
NVIDIA_SMI_TIMEOUT_S = 10.0
PRELOAD = ("metis_eval.runs.pool", "metrics.scoring", "metrics.pdm.planner", "scenarios.hwenv")
SERVER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def worker_context() -> multiprocessing.context.BaseContext:
    """The forkserver context, its server started (once per process) with :data:`PRELOAD` imported."""
    from multiprocessing import forkserver

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload([*PRELOAD, *(["torch"] if "torch" in sys.modules else [])])
    with environment(SERVER_ENV):  # the server's environment is this process's at its start
        forkserver.ensure_running()
    return ctx


def assign_gpus(num_workers: int, visible: Sequence[str]) -> list[str | None]:
    """Round robin: worker k gets ``visible[k % len(visible)]``; None for every worker if no GPU.

    Args:
        num_workers: Workers in the pool.
        visible: The GPUs the driver sees (``CUDA_VISIBLE_DEVICES`` entries).
    """
    if not visible:
        return [None] * num_workers
    return [visible[k % len(visible)] for k in range(num_workers)]


def visible_gpus(environ: dict[str, str] | None = None) -> list[str]:
    """The GPUs this process may use, without importing torch (see the module's docstring)."""
    environ = os.environ if environ is None else environ
    if "CUDA_VISIBLE_DEVICES" in environ:
        entries = [e.strip() for e in environ["CUDA_VISIBLE_DEVICES"].split(",") if e.strip()]
        # CUDA stops at the first invalid entry; -1 is the usual way to hide every GPU.
        return list(itertools.takewhile(lambda e: not e.startswith("-"), entries))
    return _nvidia_smi_gpus()


def _nvidia_smi_gpus() -> list[str]:
    """GPU indices listed by ``nvidia-smi -L`` ([] without the tool, or if it fails)."""
    tool = shutil.which("nvidia-smi")
    if tool is None:
        return []
    try:
        listing = subprocess.run([tool, "-L"], capture_output=True, text=True, timeout=NVIDIA_SMI_TIMEOUT_S)
    except (OSError, subprocess.SubprocessError):
        return []
    if listing.returncode != 0:
        return []
    count = sum(1 for line in listing.stdout.splitlines() if line.startswith("GPU "))
    return [str(k) for k in range(count)]


def wants_gpu(config) -> bool:
    """Whether the run's agent asks for a GPU: its ``device`` option (given, else its default)."""
    device = dict(config.agent_options).get("device")
    if device is None:
        from agents.registry import describe_agent

        try:  # the agent was built already, so its spec is valid; an odd one just means no GPU
            defaults = {o.name: o.default for o in describe_agent(config.agent).options}
        except Exception:  # placement is an optimisation, never the run's failure
            return False
        device = defaults.get("device")
    # ``cuda:N`` names one GPU of the driver's numbering: placing the worker would renumber it.
    return isinstance(device, str) and device.strip().lower() in GPU_DEVICES


def placement(config, num_workers: int) -> list[str | None]:
    """Each local worker's ``CUDA_VISIBLE_DEVICES`` (None: inherit the driver's)."""
    if not wants_gpu(config):  # CPU agents never look for GPUs (no nvidia-smi, no torch.cuda)
        return [None] * num_workers
    return assign_gpus(num_workers, visible_gpus())


def _worker(
    conn, output, identity: RunIdentity, threads: int, run_dir: str, slot, environ: dict[str, str], gpu: str | None
) -> None:
    """A worker process: build the agent once, then run chunks until told to stop."""
    os.environ.clear()  # the supervisor's, not the fork server's (see the module's docstring)
    os.environ.update(environ)
    _release_the_server()
    if gpu is not None:  # before the agent is built: CUDA reads it when it first initialises
        os.environ["CUDA_VISIBLE_DEVICES"] = gpu
    _die_with_parent()
    sys.stdout.flush()
    os.dup2(output.fileno(), 1)  # file descriptors, not sys.stdout: C code prints there too
    os.dup2(output.fileno(), 2)
    output.close()
    with contextlib.suppress(AttributeError, ValueError):  # a replaced stream may not reconfigure
        sys.stdout.reconfigure(line_buffering=True)
    supervise(slot)
    agent, suite = start_worker(identity, threads)
    while True:
        task = conn.recv()
        if task is None:
            return
        send = lambda row: conn.send(("row", dataclasses.asdict(row)))  # noqa: E731
        run_chunk(agent, identity, suite, task, Path(run_dir), on_row=send)
        conn.send(("done", None))


def _release_the_server() -> None:
    """Drop this worker's hold on the fork server, so that the server ends with its supervisor.

    multiprocessing hands every child of the server the server's "alive" pipe, keeping the server
    up while any child lives; a worker hanging inside an agent would then keep the server alive,
    and the server it (the kernel kills a worker when its parent, the server, dies: see
    :func:`_die_with_parent`). Closed here, the supervisor holds the only end. A process the agent
    starts through a fork server later gets a server of its own.
    """
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    alive = getattr(server, "_forkserver_alive_fd", None)
    if alive is not None:
        os.close(alive)
        server._forkserver_alive_fd = None


def _die_with_parent() -> None:
    """Ask the kernel to kill this process when its parent, the fork server, dies (Linux).

    The server ends when its supervisor does (:func:`_release_the_server`). A supervisor killed
    with SIGKILL cannot end its workers, and a worker inside a hanging agent never reads the pipe
    that would tell it; without this it would live on as an orphan.
    """
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    if os.getppid() == 1:  # the supervisor died before the request took effect
        os._exit(1)


class _Output:
    """A worker's stdout/stderr as the supervisor reads it: copied to the log and stderr, its tail kept."""

    def __init__(self, reader, log) -> None:
        self.reader, self.log = reader, log
        self.tail: collections.deque[str] = collections.deque(maxlen=TAIL_LINES)
        self.open = True

    def pump(self) -> None:
        """Copy what is waiting (one read); at the end of the stream, stop watching it."""
        try:
            data = os.read(self.reader.fileno(), 65536)
        except OSError:
            data = b""
        if not data:
            self.open = False
            self.reader.close()
            return
        self.log.write(data)
        with contextlib.suppress(OSError, ValueError):  # a closed terminal must not stop the run
            sys.stderr.buffer.write(data)
            sys.stderr.flush()
        self.tail.extend(line for line in data.decode(errors="replace").splitlines() if line.strip())

    def drain(self) -> None:
        """Read to the end (the worker is gone, so its end of the pipe is closed)."""
        while self.open:
            self.pump()

    def last_words(self) -> str:
        return self.tail[-1].strip() if self.tail else ""


@dataclasses.dataclass
class _Worker:
    process: Any
    conn: Any
    output: _Output
    slot: Any  # the deadline of the agent call in progress (time.monotonic() seconds, 0: none)
    task: Task | None = None
    reported: set[str] = dataclasses.field(default_factory=set)

    def start(self, task: Task) -> None:
        self.task, self.reported = task, set()
        with contextlib.suppress(BrokenPipeError, OSError):  # it died already: its sentinel says so next
            self.conn.send(task)

    def overdue(self, now: float) -> bool:
        deadline = self.slot.value
        return self.task is not None and deadline > 0 and now > deadline + DEADLINE_GRACE_S


@dataclasses.dataclass(frozen=True)
class Loss:
    """A worker lost in the middle of a task.

    Attributes:
        task: The task's scenes that had not sent their rows.
        timed_out: Its supervisor ended it for overstaying an agent call's deadline (else it died).
        exitcode: Its exit code (None if unknown).
        last_words: The last line it printed (a traceback's last line, say), '' if none.
    """

    task: Task
    timed_out: bool
    exitcode: int | None
    last_words: str = ""


class Pool:
    """Spawned worker processes, each with its own pipes, so a death is pinned to its task.

    Args:
        identity: The run.
        threads: torch/BLAS threads per worker.
        run_dir: The run directory (recordings, ``agents.log``).
        num_workers: How many.
        gpus: Each worker's ``CUDA_VISIBLE_DEVICES`` (see :func:`placement`); None, or a None
            entry: the worker inherits this process's environment (a Ray actor's, say).
    """

    def __init__(
        self,
        identity: RunIdentity,
        threads: int,
        run_dir: Path,
        num_workers: int,
        gpus: Sequence[str | None] | None = None,
    ) -> None:
        self.ctx = worker_context()
        self.args = (identity, threads, str(run_dir))
        self.gpus = list(gpus) if gpus is not None else [None] * num_workers
        if len(self.gpus) != num_workers:
            raise ValueError(f"gpus: expected one entry per worker ({num_workers}), found {len(self.gpus)}")
        self.log = open(Path(run_dir) / AGENT_LOG, "ab", buffering=0)  # noqa: SIM115 - closed by close()
        self.workers: list[_Worker] = [self._spawn(k) for k in range(num_workers)]

    def _spawn(self, index: int) -> _Worker:
        parent, child = self.ctx.Pipe()
        reader, writer = self.ctx.Pipe(duplex=False)
        slot = self.ctx.RawValue("d", 0.0)
        args = (child, writer, *self.args, slot, dict(os.environ), self.gpus[index])
        process = self.ctx.Process(target=_worker, args=args, daemon=True)
        process.start()
        child.close()
        writer.close()  # the worker holds the only write end: end of stream = the worker is gone
        return _Worker(process, parent, _Output(reader, self.log), slot)

    def replace(self, index: int, kill: bool = False) -> _Worker:
        """End worker ``index`` (killing it if asked), start a new one there; the old one, joined."""
        worker = self.workers[index]
        if kill:
            worker.process.kill()
        worker.conn.close()
        worker.process.join(timeout=5)
        worker.output.drain()
        self.workers[index] = self._spawn(index)  # the same slot, so the same GPU
        return worker

    def handles(self) -> dict[Any, int]:
        """What to wait on: every open output, and each busy worker's pipe and process."""
        out = {w.output.reader: k for k, w in enumerate(self.workers) if w.output.open}
        for k, w in enumerate(self.workers):
            if w.task is not None:
                out |= {w.conn: k, w.process.sentinel: k}
        return out

    def close(self) -> None:
        """Stop every worker (politely, then by force), read their last output, close the log."""
        for worker in self.workers:
            with contextlib.suppress(BrokenPipeError, OSError):
                worker.conn.send(None)
        for worker in self.workers:
            worker.process.join(timeout=10)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join(timeout=5)
            worker.conn.close()
            worker.output.drain()
        self.log.close()


def local_pool(identity, suite, tasks: Sequence[Task], run_dir: Path, execution: Execution, sink: Sink) -> None:
    """Run ``tasks`` on ``execution.workers`` local worker processes, rows to ``sink`` as they come."""
    pending = collections.deque(tasks)
    num_workers = min(execution.workers, len(tasks))
    pool = Pool(identity, execution.threads, run_dir, num_workers, placement(identity.config, num_workers))
    try:
        while pending or any(w.task is not None for w in pool.workers):
            for worker in pool.workers:
                if worker.task is None and pending:
                    worker.start(pending.popleft())
            handles = pool.handles()
            ready = wait(list(handles), timeout=POLL_S)
            busy = [k for k, w in enumerate(pool.workers) if w.task is not None]
            for index in dict.fromkeys([handles[r] for r in ready] + busy):  # in order, each once
                event = _serve(pool, index, ready)
                if isinstance(event, Loss):
                    handle_loss(identity, suite, event, pending, sink)
                elif event is not None and event[0] == "row":
                    sink([SceneRow.from_dict(event[1])])
    finally:
        pool.close()


def host_task(pool: Pool, task: Task) -> Iterator[tuple[str, Any]]:
    """Run ``task`` on the pool's one worker: what a Ray actor streams back to its driver.

    Yields:
        ``("row", row dict)`` as each scene finishes, then ``("done", None)`` or ``("lost", Loss)``.
    """
    pool.workers[0].start(task)
    while True:
        event = _serve(pool, 0, wait(list(pool.handles()), timeout=POLL_S))
        if isinstance(event, Loss):
            yield ("lost", event)
            return
        if event is not None:
            yield event
            if event[0] == "done":
                return


def _serve(pool: Pool, index: int, ready: list) -> tuple[str, Any] | Loss | None:
    """One step of a worker: its output, a message it sent, its death, or its deadline passing."""
    worker = pool.workers[index]
    if worker.output.open and worker.output.reader in ready:
        worker.output.pump()
    if worker.task is None:
        return None
    if worker.conn in ready:
        message = _receive(worker.conn)
        if message is not None and message[0] == "row":
            worker.reported.add(message[1]["scene_id"])
            return message
        if message is not None:
            worker.task = None
            return message
        return _lose(pool, index, timed_out=False)
    if worker.process.sentinel in ready:
        return _lose(pool, index, timed_out=False)
    if worker.overdue(time.monotonic()):
        return _lose(pool, index, timed_out=True)
    return None


def _lose(pool: Pool, index: int, timed_out: bool) -> Loss:
    """End a worker that died or overstayed (a new one takes its place); what it had not finished."""
    task = pool.workers[index].task
    reported = pool.workers[index].reported
    pool.workers[index].task = None
    old = pool.replace(index, kill=timed_out)
    unfinished = dataclasses.replace(task, scene_ids=tuple(s for s in task.scene_ids if s not in reported))
    return Loss(unfinished, timed_out, old.process.exitcode, old.output.last_words())


def handle_loss(identity, suite, loss: Loss, pending: collections.deque, sink: Sink) -> None:
    """Retry a lost worker's unfinished scenes, or store them as lost (every backend)."""
    task = loss.task
    if not task.scene_ids:
        return
    if not loss.timed_out:
        said = f": {loss.last_words}" if loss.last_words else ""
        why = f"the worker process died (exit code {loss.exitcode}) running this scene{said}"
        retry(identity, suite, task, why, pending, sink)
    elif len(task.scene_ids) > 1:  # which scene's planning hung is unknown: each runs again alone
        pending.extend(Task((scene_id,), task.attempt + 1) for scene_id in task.scene_ids)
    else:
        timeout = identity.config.step_timeout
        why = f"the agent did not return from a call within {timeout:g} s (step timeout); its worker was ended"
        sink(lost_rows(identity, suite, task, why, outcome="timeout"))


def _receive(conn) -> tuple[str, Any] | None:
    try:
        return conn.recv()
    except (EOFError, OSError):
        return None
