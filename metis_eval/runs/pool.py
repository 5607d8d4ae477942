"""Worker processes: the local backend's pool, and what each Ray actor hosts.

Workers are forked from one server process per supervisor (multiprocessing's ``forkserver``),
which imported the worker's modules once when it started (:func:`preload`: what the run's
task, mode and traffic use, and torch if the supervisor had imported it): a worker then starts
in milliseconds rather than importing numpy, scipy, highway-env and torch afresh (seconds per
worker on 2 cores), which a leaderboard's cells or a test session would otherwise pay once per
worker. The server is forked, never the supervisor: it has run no thread (no OpenMP or BLAS
pool), which is what makes a fork after torch unsafe. It starts with BLAS pinned to one thread
(:data:`SERVER_ENV`): numpy's BLAS reads its thread count once, at import; torch's threads are
set per worker. Each worker takes the supervisor's environment as it was when the worker
started (the server's is that of its own start), and, as spawned processes do, its
``sys.path`` and working directory.

Each worker has three channels to whoever supervises it:

- a pipe for tasks and results: it sends ``("row", row)`` as each scene finishes and
  ``("done", None)`` after each chunk;
- its stdout and stderr, file descriptors 1 and 2 (so C code and subprocesses too), as one pipe
  the supervisor copies to the run's ``agents.log`` and to its own stderr: whatever an agent
  prints never reaches the run's stdout, and it survives the worker's death (the kernel holds
  what was written until the supervisor reads it), so a dead worker's last words name the cause;
- the deadlines, kept by the supervisor in its own memory by its own clock: building the agent,
  each agent call (``act``, ``act_batch``, ``reset``; the worker reports each call's start and
  end on its pipe, and a call may last at most the step timeout whatever it reports), and the
  harness's work between calls (:data:`HARNESS_S`). A worker past a deadline by
  :data:`DEADLINE_GRACE_S`, or reporting more calls than a task can make
  (:data:`MAX_CALLS_PER_SCENE`), is ended with everything it started, which no agent can catch
  or block. An agent runs in the worker's process, so it could forge the worker's reports; the
  most that buys it is what an agent taking just under the step timeout on every call of its
  scenes would get.

A worker builds the agent as its first act and reports the agent's :class:`AgentFacts` (or what
building raised): the driver itself never imports an agent's module. Each worker leads its own
process tree (:mod:`metis_eval.runs.processes`): what an agent starts is ended with the worker.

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
from collections.abc import Iterable, Iterator, Sequence
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from metis_eval.rollout.acting import StepTimeout, deadline, supervise
from metis_eval.runs import processes
from metis_eval.runs.chunks import (
    AgentBuildError,
    AgentFacts,
    RunIdentity,
    Sink,
    Task,
    environment,
    failure_info,
    lost_rows,
    rebuilt,
    retry,
    run_chunk,
    start_worker,
)
from metis_eval.runs.config import Execution, ScoreConfig
from metis_eval.runs.store import SceneRow

MAX_MESSAGES = 256  # a worker's reports read in one turn before its deadlines are checked
POLL_S = 0.2  # how often a supervisor looks at its workers' agent-call deadlines
DEADLINE_GRACE_S = 1.0  # past the deadline a cooperative agent has had its SIGALRM: end the worker
HARNESS_S = 900.0  # the harness's own work between two agent calls (scene loading, scoring, recording)
MAX_CALLS_PER_SCENE = 1000  # agent calls a scene may report (a closed-loop scene makes about 20)
DRAIN_S = 2.0  # how long a gone worker's output is read: a process it left may hold the pipe
MARKER = "METIS_EVAL_WORKER"  # in each worker's environment, which the processes it starts inherit
AGENT_LOG = "agents.log"
TAIL_LINES = 20  # what a supervisor keeps of each worker's output, to name why it died
GPU_DEVICES = ("auto", "cuda")  # agent ``device`` values that place workers on GPUs
NVIDIA_SMI_TIMEOUT_S = 10.0
SERVER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def preload(configs: Iterable[ScoreConfig]) -> list[str]:
    """What the workers of runs with these configs import that the driver does not, for the fork server.

    Only what the runs use: the scorer and PDM-Closed for driving, highway-env (through the
    reactive drivers) where traffic reacts, which a closed-loop drive's second stage always
    does, NAVSIM's IDM for its traffic; a walk needs none of them (highway-env alone is about a
    second of a 2-core machine's CPU at every run's start). A built-in agent's module (with
    Metis, torch), never another agent's (:func:`agents.registry.builtin_module`); torch where
    the driver has imported it. A module left out costs time, never correctness: each worker
    imports it on first use.
    """
    from agents.registry import builtin_module

    modules = ["metis_eval.runs.pool"]
    for config in configs:
        modules += filter(None, [builtin_module(config.agent)])
        if config.task != "drive":
            continue
        modules += ["metrics.scoring", "metrics.pdm.planner"]
        if config.mode == "closed-loop" or config.traffic != "log":
            modules.append("scenarios.reactive")
        if config.traffic == "navsim-idm":
            modules.append("scenarios.navsim_idm")
    if "torch" in sys.modules:
        modules.append("torch")
    return list(dict.fromkeys(modules))


def worker_context(
    configs: Iterable[ScoreConfig] = (), modules: Sequence[str] = ()
) -> multiprocessing.context.BaseContext:
    """The forkserver context, its server started (once per process) with :func:`preload` of ``configs`` imported.

    The server this process starts first serves every later run of the process, whatever it
    preloaded: a leaderboard starts it for all its cells at once.

    Args:
        configs: The runs whose workers the server will fork.
        modules: Further modules for the server to import, for other processes forked from it
            (training ranks: ``torch.distributed.fsdp``, and ``torch._dynamo``, which torch's
            optimisers import on first use: 1.9 s of a 2-core machine's CPU a process, measured).
    """
    from multiprocessing import forkserver

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(dict.fromkeys([*preload(configs), *modules])))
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

        try:  # read from source, never imported here; an odd spec just means no GPU
            defaults = {o.name: o.default for o in describe_agent(config.agent, imports=False).options}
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
    conn, output, config: ScoreConfig, threads: int, run_dir: str, environ: dict[str, str], gpu: str | None
) -> None:
    """A worker process: build the agent (reporting its facts), then run chunks until told to stop."""
    os.environ.clear()  # the supervisor's, not the fork server's (see the module's docstring)
    os.environ.update(environ)
    _release_the_server()
    processes.lead_own_tree()
    if gpu is not None:  # before the agent is built: CUDA reads it when it first initialises
        os.environ["CUDA_VISIBLE_DEVICES"] = gpu
    _die_with_parent()
    sys.stdout.flush()
    os.dup2(output.fileno(), 1)  # file descriptors, not sys.stdout: C code prints there too
    os.dup2(output.fileno(), 2)
    output.close()
    with contextlib.suppress(AttributeError, ValueError):  # a replaced stream may not reconfigure
        sys.stdout.reconfigure(line_buffering=True)
    supervise(conn.send)
    try:
        built = _build(conn, config, threads)
        if built is not None:
            _serve_chunks(conn, *built, Path(run_dir))
    finally:
        processes.end_descendants(os.getpid())  # what the agent started ends with the worker


def _build(conn, config: ScoreConfig, threads: int):
    """The agent and suite, built under the step timeout; its facts, or what building raised, reported."""
    try:
        with deadline(config.step_timeout, "build the agent"):
            agent, suite = start_worker(config, threads)
    except (Exception, SystemExit, StepTimeout) as err:  # the agent's failure, reported for the driver to name
        # A build past the step timeout that the alarm ended is a timeout, as one the supervisor ends is.
        conn.send(("build_failed", failure_info(err) | {"timed_out": isinstance(err, StepTimeout)}))
        return None
    conn.send(("ready", dataclasses.asdict(AgentFacts.of(agent))))
    return agent, suite


def _serve_chunks(conn, agent, suite, run_dir: Path) -> None:
    while True:
        message = conn.recv()
        if message is None:
            return
        identity, task = message
        send = lambda row: conn.send(("row", dataclasses.asdict(row)))  # noqa: E731
        run_chunk(agent, identity, suite, task, run_dir, on_row=send)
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

    def drain(self, limit_s: float = DRAIN_S) -> None:
        """Read to the end, for at most ``limit_s``: a process the gone worker left may hold the pipe."""
        end = time.monotonic() + limit_s
        while self.open:
            left = end - time.monotonic()
            if left <= 0 or not wait([self.reader], timeout=left):
                self.open = False
                self.reader.close()
                return
            self.pump()

    def last_words(self) -> str:
        return self.tail[-1].strip() if self.tail else ""


@dataclasses.dataclass
class _Worker:
    """A worker process as its supervisor sees it; every deadline here is the supervisor's own.

    Attributes:
        deadline: ``time.monotonic()`` past which the worker is ended (0: none): building the
            agent, the agent call in progress, or the harness's work between calls.
        facts: What the worker reported of its agent once built (None: not yet).
        failure: What building the agent raised, as the worker reported it.
        calls: Agent calls reported in the current task.
        in_call: Whether the last report was a call's start (a second start cannot extend it).
        retired: It failed without a task to lose: no more tasks go to it.
    """

    process: Any
    conn: Any
    output: _Output
    step_timeout: float
    marker: str
    deadline: float = 0.0
    facts: AgentFacts | None = None
    failure: dict | None = None
    task: Task | None = None
    reported: set[str] = dataclasses.field(default_factory=set)
    calls: int = 0
    in_call: bool = False
    retired: bool = False

    @property
    def building(self) -> bool:
        """Still building the agent: it has not reported the agent's facts yet."""
        return self.facts is None

    @property
    def busy(self) -> bool:
        """Building the agent or running a task: something of the run's is under way in it."""
        return self.task is not None or self.building

    @property
    def waiting(self) -> bool:
        """Built and without a task: nothing of the agent's runs on the harness's behalf."""
        return not self.busy

    def start(self, identity: RunIdentity, task: Task) -> None:
        self.task, self.reported, self.calls, self.in_call = task, set(), 0, False
        if not self.building:  # while it builds, the build's deadline holds
            self.deadline = time.monotonic() + HARNESS_S
        with contextlib.suppress(BrokenPipeError, OSError):  # it died already: its sentinel says so next
            self.conn.send((identity, task))

    def note(self, message: Any) -> tuple[str, Any] | None:
        """Take one message; a row, a task's end or a build's outcome is returned, a call's report kept here.

        Raises:
            ValueError: A message the worker's protocol does not have (an agent writing on its pipe).
        """
        kind, value = _parts(message)
        now = time.monotonic()
        if kind == "call":  # a call lasts at most the step timeout, whatever the report says
            self.calls += 1
            limit = now + min(float(value), self.step_timeout) + DEADLINE_GRACE_S
            self.deadline = min(self.deadline, limit) if self.in_call and self.deadline else limit
            self.in_call = True
        elif kind == "idle" and self.in_call:  # the harness's turn; a repeated "idle" buys nothing
            self.in_call = False
            self.deadline = now + HARNESS_S if self.busy else 0.0
        elif kind == "ready":
            self.facts = AgentFacts(**value)
            self.deadline = now + HARNESS_S if self.task is not None else 0.0
        elif kind == "build_failed":
            self.failure = dict(value)
        elif kind == "done":
            self.task, self.deadline, self.in_call = None, 0.0, False
        elif kind == "row":
            self.reported.add(value["scene_id"])
        return None if kind in ("call", "idle") else (kind, value)  # a stray "idle" is ignored

    def overdue(self, now: float) -> bool:
        """Past its deadline, or reporting more agent calls than its task's scenes can make."""
        if self.waiting:
            return False  # waiting for a task: nothing of the agent's is running on the harness's behalf
        too_many = self.task is not None and self.calls > MAX_CALLS_PER_SCENE * len(self.task.scene_ids)
        return too_many or (self.deadline > 0 and now > self.deadline)


def _parts(message: Any) -> tuple[str, Any]:
    kinds = ("call", "idle", "ready", "build_failed", "row", "done")
    if not (isinstance(message, tuple) and len(message) == 2 and message[0] in kinds):
        raise ValueError(f"the worker sent {type(message).__name__} that is no message of its protocol")
    return message


@dataclasses.dataclass(frozen=True)
class Loss:
    """A worker lost in the middle of a task.

    Attributes:
        task: The task's scenes that had not sent their rows.
        timed_out: Its supervisor ended it for overstaying an agent call's deadline (else it died).
        exitcode: Its exit code (None if unknown).
        last_words: The last line it printed (a traceback's last line, say), '' if none.
        failure: What building the agent raised in it, if that is how it was lost.
    """

    task: Task
    timed_out: bool
    exitcode: int | None
    last_words: str = ""
    failure: dict | None = None


class Pool:
    """Worker processes forked from a fork server, each with its own pipes, so a death is pinned to its task.

    Each worker builds the agent as it starts; the first one's report gives the driver the
    agent's facts (:meth:`await_facts`).

    Args:
        config: The run's config (the agent each worker builds).
        threads: torch/BLAS threads per worker.
        run_dir: The run directory (recordings, ``agents.log``).
        num_workers: How many to start now (:meth:`grow` adds more).
        gpus: Each worker's ``CUDA_VISIBLE_DEVICES`` (see :func:`placement`); None, or a None
            entry: the worker inherits this process's environment (a Ray actor's, say).
    """

    def __init__(
        self,
        config: ScoreConfig,
        threads: int,
        run_dir: Path,
        num_workers: int,
        gpus: Sequence[str | None] | None = None,
    ) -> None:
        self.ctx = worker_context([config])
        self.config, self.threads, self.run_dir = config, threads, str(run_dir)
        self.gpus = list(gpus) if gpus is not None else [None] * num_workers
        if len(self.gpus) < num_workers:
            raise ValueError(f"gpus: expected one entry per worker ({num_workers}), found {len(self.gpus)}")
        self.log = open(Path(run_dir) / AGENT_LOG, "ab", buffering=0)  # noqa: SIM115 - closed by close()
        self.workers: list[_Worker] = []
        self.facts: AgentFacts | None = None  # once the first worker has built the agent
        self.grow(num_workers)

    def grow(self, num_workers: int) -> None:
        """Start workers until there are ``num_workers``."""
        while len(self.workers) < num_workers:
            self.workers.append(self._spawn(len(self.workers)))

    def _spawn(self, index: int) -> _Worker:
        parent, child = self.ctx.Pipe()
        reader, writer = self.ctx.Pipe(duplex=False)
        marker = os.urandom(8).hex()
        environ = {**os.environ, MARKER: marker}
        gpu = self.gpus[index] if index < len(self.gpus) else None
        args = (child, writer, self.config, self.threads, self.run_dir, environ, gpu)
        process = self.ctx.Process(target=_worker, args=args, daemon=True)
        process.start()
        child.close()
        writer.close()  # the worker (and what it starts) holds the write end: end of stream = all gone
        output = _Output(reader, self.log)
        return _Worker(process, parent, output, self.config.step_timeout, marker, time.monotonic() + HARNESS_S)

    def await_facts(self) -> AgentFacts | None:
        """The agent's facts, as the first worker reports them once it has built the agent.

        Returns:
            The facts; None if building overstayed the step timeout (the worker is ended).

        Raises:
            AgentBuildError: What building raised, or the worker's death while building.
        """
        worker = self.workers[0]
        while worker.building:
            event = _serve(self, 0, wait(list(self.handles()), timeout=POLL_S))
            if isinstance(event, Loss):
                if event.timed_out:
                    return None
                raise AgentBuildError(self._build_failure(event))
        self.facts = worker.facts
        return self.facts

    def _build_failure(self, loss: Loss) -> BaseException:
        if loss.failure is not None:
            return rebuilt(loss.failure)
        said = f": {loss.last_words}" if loss.last_words else ""
        return RuntimeError(f"the worker process died (exit code {loss.exitcode}) building the agent{said}")

    def replace(self, index: int, kill: bool = False) -> _Worker:
        """End worker ``index`` (killing it and its tree if asked), start a new one there; the old one, ended."""
        worker = self.workers[index]
        if kill:
            processes.end_tree(worker.process.pid)
        worker.conn.close()
        worker.process.join(timeout=5)
        _end(worker)
        self.workers[index] = self._spawn(index)  # the same slot, so the same GPU
        return worker

    def handles(self) -> dict[Any, int]:
        """What to wait on: every open output, and each working or building worker's pipe and process."""
        out = {w.output.reader: k for k, w in enumerate(self.workers) if w.output.open}
        for k, w in enumerate(self.workers):
            if not w.retired and w.busy:
                out |= {w.conn: k, w.process.sentinel: k}
        return out

    def close(self) -> None:
        """Stop every worker (politely, then by force, with its tree), read their last output, close the log."""
        for worker in self.workers:
            with contextlib.suppress(BrokenPipeError, OSError):
                worker.conn.send(None)
        for worker in self.workers:
            worker.process.join(timeout=10)
            if worker.process.is_alive():
                processes.end_tree(worker.process.pid)
                worker.process.join(timeout=5)
            worker.conn.close()
            _end(worker)
        self.log.close()


def _end(worker: _Worker) -> None:
    """After a worker is gone: end whatever it started that escaped its tree, read its last output."""
    processes.end_marked(MARKER, worker.marker)
    worker.output.drain()


def local_pool(pool: Pool, identity, suite, tasks: Sequence[Task], execution: Execution, sink: Sink) -> None:
    """Run ``tasks`` on the pool, grown to ``execution.workers`` (at most one per task), rows to ``sink``."""
    pending = collections.deque(tasks)
    pool.grow(min(execution.workers, len(tasks)))
    while pending or any(w.task is not None for w in pool.workers):
        for worker in pool.workers:
            if worker.task is None and not worker.retired and pending:
                worker.start(identity, pending.popleft())
        if pending and all(w.retired for w in pool.workers):
            _no_workers_left(pool, identity, suite, pending, sink)
            return
        handles = pool.handles()
        ready = wait(list(handles), timeout=POLL_S)
        busy = [k for k, w in enumerate(pool.workers) if w.busy]
        for index in dict.fromkeys([handles[r] for r in ready] + busy):  # in order, each once
            event = _serve(pool, index, ready)
            if isinstance(event, Loss):
                handle_loss(identity, suite, event, pending, sink)
            elif event is not None and event[0] == "row":
                sink([SceneRow.from_dict(event[1])])


def _no_workers_left(pool: Pool, identity, suite, pending: collections.deque, sink: Sink) -> None:
    """Every worker failed to start (after the first had built the agent): the rest are ``sim_error``."""
    failure = next((w.failure for w in pool.workers if w.failure is not None), None)
    why = f": {failure['message']}" if failure else ""
    while pending:
        sink(lost_rows(identity, suite, pending.popleft(), f"no worker process could build the agent{why}"))


def host_task(pool: Pool, identity: RunIdentity, task: Task) -> Iterator[tuple[str, Any]]:
    """Run ``task`` on the pool's one worker: what a Ray actor streams back to its driver.

    Yields:
        ``("row", row dict)`` as each scene finishes, then ``("done", None)`` or ``("lost", Loss)``.
    """
    pool.workers[0].start(identity, task)
    while True:
        event = _serve(pool, 0, wait(list(pool.handles()), timeout=POLL_S))
        if isinstance(event, Loss):
            yield ("lost", event)
            return
        if event is not None and event[0] in ("row", "done"):
            yield event
            if event[0] == "done":
                return


def _serve(pool: Pool, index: int, ready: list) -> tuple[str, Any] | Loss | None:
    """One step of a worker: its output, a message it sent, its death, or a deadline passing."""
    worker = pool.workers[index]
    if worker.output.open and worker.output.reader in ready:
        worker.output.pump()
    if worker.retired or worker.waiting:
        return None
    if worker.conn in ready:
        for _ in range(MAX_MESSAGES):  # bounded: a worker that never stops writing is still timed
            event = _message(pool, index)
            if event is not None:
                return event
            if worker.retired or worker.waiting or not _pending(worker):
                break
    elif worker.process.sentinel in ready:
        return _lose(pool, index, timed_out=False)
    if worker.retired:
        return None
    if worker.overdue(time.monotonic()):
        return _lose(pool, index, timed_out=True)
    return None


def _pending(worker: _Worker) -> bool:
    try:
        return not worker.conn.closed and worker.conn.poll(0)
    except (OSError, EOFError):
        return True  # the next read finds the end of the pipe


def _message(pool: Pool, index: int) -> tuple[str, Any] | Loss | None:
    """The worker's next message, kept or returned; a closed pipe or a message off protocol loses it."""
    worker = pool.workers[index]
    message = _receive(worker.conn)
    if message is None:
        return _lose(pool, index, timed_out=False)
    try:
        event = worker.note(message)
    except (ValueError, TypeError, KeyError) as err:  # what the agent wrote on the harness's pipe
        return _lose(pool, index, timed_out=False, why=str(err))
    if event is not None and event[0] == "build_failed" and (worker.task is not None or event[1].get("timed_out")):
        # a build that failed after the first worker's succeeded, or one the alarm ended (a timeout)
        return _lose(pool, index, timed_out=bool(event[1].get("timed_out")))
    return event


def _lose(pool: Pool, index: int, timed_out: bool, why: str = "") -> Loss | None:
    """End a worker that died, overstayed or broke protocol; what it had not finished.

    A worker with a task is replaced. One without (it was building the agent) is retired: while
    the run still waits for the agent's facts its loss is the build's outcome
    (:meth:`Pool.await_facts`); later, another worker's start failing costs nothing.
    """
    worker = pool.workers[index]
    task, failure, kill = worker.task, worker.failure, timed_out or bool(why)
    if task is None:
        _retire(worker, kill)
        words = why or (failure["message"] if failure else worker.output.last_words())
        return Loss(Task(()), timed_out, worker.process.exitcode, words, failure) if pool.facts is None else None
    worker.task = None
    old = pool.replace(index, kill=kill)
    words = why or (f"building the agent failed: {failure['message']}" if failure else old.output.last_words())
    unfinished = dataclasses.replace(task, scene_ids=tuple(s for s in task.scene_ids if s not in worker.reported))
    return Loss(unfinished, timed_out, old.process.exitcode, words, failure)


def _retire(worker: _Worker, kill: bool) -> None:
    if kill:
        processes.end_tree(worker.process.pid)
    worker.conn.close()
    worker.process.join(timeout=5)
    _end(worker)
    worker.retired = True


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
