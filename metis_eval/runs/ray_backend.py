"""The Ray backend (``pip install metis-eval[ray]``): one actor per worker, same chunks and rows.

Safe defaults: without ``--address`` a private local Ray is started for the run, in Ray's
local-only mode: every Ray process (GCS, raylet, object and node managers, agents, workers, the
driver) listens on 127.0.0.1 only, none looks for the machine's address or asks a cloud metadata
service what machine it is on, no dashboard process runs, and the object store is bounded; it is
shut down when the run ends. ``tests/reliability/test_ray_private.py`` checks this on the socket
table of a real run.

Actors import this project's own packages whatever folder the run starts from (Ray puts the
driver's working directory first on its workers' ``sys.path``, so a folder with an ``agents/``
directory used to shadow the project's). An actor that dies is retried like a dead local worker,
and the ``sim_error`` row names the cause from the actor's error or its Ray worker log.

Actors write recordings straight into the run directory, so on a multi-node cluster the run
directory must be on storage every node mounts at the same path. Rows travel back to the driver,
which alone writes the results store.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import importlib
import os
import re
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

OBJECT_STORE_BYTES = 256 * 1024 * 1024
LOOPBACK = "127.0.0.1"
# Every process of a local Ray inherits these from the driver when ray.init starts it.
LOCAL_ONLY_ENV = {
    # Ray's local-only mode (its default on macOS and Windows): a process that asks for the node's
    # address gets loopback instead of the address it would find by routing toward 8.8.8.8.
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
    "RAY_USAGE_STATS_ENABLED": "0",
}
PROJECT_PACKAGES = ("metis_eval", "agents", "scenarios", "metrics")
SETUP_HOOK = f"{__name__}.import_project_packages"
CAUSE_CHARS = 400  # a sim_error row names the cause, it does not carry the whole traceback
LOG_TAIL_BYTES = 64 * 1024

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_PID = re.compile(r"\bpid[=:]\s*(\d+)")
_EXCEPTION_LINE = re.compile(
    r"^\s*((?:[A-Za-z_]\w*\.)*[A-Z]\w*(?:Error|Exception|Exit|Interrupt)(?::.*)?|Fatal Python error:.*)$", re.M
)
_EXIT_DETAIL = re.compile(r"Worker exit detail: (.*)")


def import_project_packages() -> None:
    """Ray's worker setup hook: import the project's packages before any task runs.

    Ray runs this when a worker process starts, before the first task puts the driver's working
    directory first on ``sys.path``; a package imported now stays in ``sys.modules``, so an
    ``agents/`` (or ``scenarios/``, ...) folder where the run was started cannot replace it later.
    """
    for name in PROJECT_PACKAGES:
        importlib.import_module(name)


class _Host:
    """The actor body: one worker process it supervises, each chunk streamed back row by row.

    The agent runs in a worker process of the actor (:class:`metis_eval.runs.pool.Pool`), not
    in the actor itself, so the step timeout is enforced from outside the agent and what the
    agent prints goes to the run's ``agents.log``, exactly as with the local backend.
    """

    def __init__(self, identity, threads: int, run_dir: str) -> None:
        from metis_eval.runs.pool import Pool

        _project_first_on_path()  # the worker process inherits sys.path
        self.identity = identity
        self.pool = Pool(identity.config, threads, Path(run_dir), 1)

    def run(self, task) -> Iterator[tuple]:
        """``("row", row dict)`` per finished scene, then ``("done", None)`` or ``("lost", Loss)``."""
        from metis_eval.runs.pool import host_task

        yield from host_task(self.pool, self.identity, task)


def _project_first_on_path() -> None:
    """Put the folder holding this project's packages first on ``sys.path``.

    Ray has put the run's working directory first by now; a worker process spawned from here
    starts with this ``sys.path``, and must find the project's ``agents``, not a folder's.
    """
    import metis_eval

    root = str(Path(metis_eval.__file__).resolve().parents[1])
    if root in sys.path:
        sys.path.remove(root)
    sys.path.insert(0, root)


def _no_dashboard(_node, *args, **kwargs) -> None:
    """Stands in for ``ray._private.node.Node.start_api_server`` while a private Ray starts."""


@contextlib.contextmanager
def _local_only() -> Iterator[None]:
    """Ray's local-only mode, and no dashboard process, while ``ray.init`` starts a private Ray.

    ``ray.init(_node_ip_address="127.0.0.1")`` swaps loopback for the machine's address unless
    local-only mode is on, which the driver's Ray read when it was imported: set it there, and in
    the environment every process Ray starts inherits. With ``include_dashboard=False`` Ray still
    starts a dashboard process for its usage-stats module, which asks cloud metadata services
    (169.254.169.254, metadata.google.internal) what machine it runs on whether or not usage stats
    are enabled; nothing here needs that process, so it is not started. All of it is undone once
    the Ray is up: the processes have their environment, and the driver keeps its node address.
    """
    from ray._private import node, ray_constants

    from metis_eval.runs.chunks import environment

    saved = ray_constants.ENABLE_RAY_CLUSTER, node.Node.start_api_server
    ray_constants.ENABLE_RAY_CLUSTER, node.Node.start_api_server = False, _no_dashboard
    try:
        with environment(LOCAL_ONLY_ENV):
            yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER, node.Node.start_api_server = saved


def _init(address: str | None, workers: int) -> bool:
    """Connect to (or start) Ray; True if this run started it."""
    import ray

    if ray.is_initialized():
        return False
    # Ray starts workers at nice 15; next to any other busy process (a second run, a training
    # job) that made chunks 30x slower here (measured). Scoring is the job, so run at normal priority.
    os.environ.setdefault("RAY_worker_niceness", "0")
    runtime_env = {"worker_process_setup_hook": SETUP_HOOK}
    if address:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
        return True
    with _local_only():
        ray.init(
            num_cpus=workers,
            include_dashboard=False,
            dashboard_host=LOOPBACK,
            _node_ip_address=LOOPBACK,
            object_store_memory=OBJECT_STORE_BYTES,
            log_to_driver=False,
            configure_logging=False,
            runtime_env=runtime_env,
        )
    return True


# ---- why an actor died -------------------------------------------------------------------


def death_cause(err: BaseException) -> str:
    """One line on what killed an actor: the exception it raised, or the end of its worker log.

    Ray's own message says only that the actor died (and, for a process that vanished, its pid and
    exit detail); the cause is in the traceback Ray attaches, or else in the worker's ``.err`` log.
    """
    text = _ANSI.sub("", str(err))
    cause = _last_exception(text)
    if cause is None:  # the process ended without a Python exception: its log, then Ray's account
        cause = "; ".join(part for part in (_worker_log_cause(text), _exit_detail(text)) if part)
    return f"{type(err).__name__}: {cause}"[:CAUSE_CHARS]


def _last_exception(text: str) -> str | None:
    found = _EXCEPTION_LINE.findall(text)
    return found[-1].strip() if found else None


def _exit_detail(text: str) -> str:
    detail = _EXIT_DETAIL.search(text)
    return detail.group(1).strip() if detail else " ".join(text.split()) or "no message from Ray"


def _worker_log_cause(text: str) -> str | None:
    """The last exception (or last line) of the dead worker's ``.err`` log, when it is on this machine."""
    pid = _PID.search(text)
    logs = _logs_dir()
    if pid is None or logs is None:
        return None
    for path in sorted(logs.glob(f"worker-*-{pid.group(1)}.err"), reverse=True):
        try:
            with path.open("rb") as log:
                log.seek(max(0, path.stat().st_size - LOG_TAIL_BYTES))
                tail = _ANSI.sub("", log.read().decode(errors="replace"))
        except OSError as read_error:  # the message is still worth having without the log
            return f"(worker log {path.name} unreadable: {read_error})"
        lines = [line.strip() for line in tail.splitlines() if line.strip()]
        if lines:
            return f"{_last_exception(tail) or lines[-1]} (from {path.name})"
    return None


def _logs_dir() -> Path | None:
    """The session's log folder of the Ray node this driver runs on (None when not connected)."""
    from ray._private import worker

    node = worker._global_node
    return Path(node.get_logs_dir_path()) if node is not None else None


# ---- the run -----------------------------------------------------------------------------


def actor_options(execution) -> dict:
    """``ray.remote`` options of each worker actor.

    With ``gpus_per_worker`` > 0 the actor requests that many GPUs (a fraction shares one) and Ray
    sets its ``CUDA_VISIBLE_DEVICES``, which the actor's worker process inherits.
    """
    options = {"num_cpus": 1, "max_restarts": 0, "max_task_retries": 0}
    if execution.gpus_per_worker > 0:
        options["num_gpus"] = execution.gpus_per_worker
    return options


def run(identity, suite, tasks: Sequence, run_dir: Path, execution, sink) -> None:
    """Run ``tasks`` on Ray actors, committing each scene's row through ``sink`` as it arrives."""
    try:
        import ray
    except ImportError:
        raise RuntimeError("the Ray backend needs Ray: pip install 'metis-eval[ray]'") from None

    started = _init(execution.address, execution.workers)
    actor_class = ray.remote(**actor_options(execution))(_Host)
    # Absolute: an actor's working directory is wherever its raylet was started.
    where = str(Path(run_dir).resolve())
    spawn = lambda: actor_class.remote(identity, execution.threads, where)  # noqa: E731
    actors = [spawn() for _ in range(execution.workers)]
    pending = collections.deque(tasks)
    running: dict = {}  # streamed generator -> (actor index, task, scenes already reported)
    try:
        while pending or running:
            busy = {index for index, _, _ in running.values()}
            for index in range(len(actors)):
                if index not in busy and pending:
                    task = pending.popleft()
                    running[actors[index].run.remote(task)] = (index, task, set())
            ready, _ = ray.wait(list(running), num_returns=1)
            if _take(ray, ready[0], running, identity, suite, pending, sink):
                actors[running.pop(ready[0])[0]] = spawn()
    finally:
        for actor in actors:
            ray.kill(actor)
        if started:
            ray.shutdown()


def _take(ray, stream, running: dict, identity, suite, pending: collections.deque, sink) -> bool:
    """Handle one item of an actor's stream; True if the actor died (the caller replaces it)."""
    from metis_eval.runs.chunks import retry
    from metis_eval.runs.pool import handle_loss
    from metis_eval.runs.store import SceneRow

    _, task, reported = running[stream]
    try:
        kind, value = ray.get(next(stream))
    except StopIteration:  # the stream ended without its last word: treat as done
        running.pop(stream)
        return False
    except ray.exceptions.RayActorError as err:
        unfinished = dataclasses.replace(task, scene_ids=tuple(s for s in task.scene_ids if s not in reported))
        retry(identity, suite, unfinished, f"the Ray actor died running this scene ({death_cause(err)})", pending, sink)
        return True
    if kind == "row":
        reported.add(value["scene_id"])
        sink([SceneRow.from_dict(value)])
        return False
    running.pop(stream)
    if kind == "lost":
        handle_loss(identity, suite, value, pending, sink)
    return False
