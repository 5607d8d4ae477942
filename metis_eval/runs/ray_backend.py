"""The Ray backend (``pip install metis-eval[ray]``): one actor per worker, same chunks and rows.

Safe defaults: without ``--address`` a private local Ray is started with the dashboard off,
bound to 127.0.0.1, and a bounded object store; it is shut down when the run ends. Actors write
recordings straight into the run directory, so on a multi-node cluster the run directory must be
on storage every node mounts at the same path. Rows travel back to the driver, which alone writes
the results store.
"""

from __future__ import annotations

import collections
import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

OBJECT_STORE_BYTES = 256 * 1024 * 1024


class _Worker:
    """The actor body: build the agent once, run chunks."""

    def __init__(self, identity, threads: int, run_dir: str) -> None:
        from metis_eval.runs.execute import start_worker

        self.identity, self.run_dir = identity, Path(run_dir)
        self.agent, self.suite = start_worker(identity, threads)

    def run(self, task) -> list[dict]:
        from metis_eval.runs.execute import run_chunk

        rows = run_chunk(self.agent, self.identity, self.suite, task, self.run_dir)
        return [dataclasses.asdict(r) for r in rows]


def _init(address: str | None, workers: int) -> bool:
    """Connect to (or start) Ray; True if this run started it."""
    import ray

    if ray.is_initialized():
        return False
    # Ray starts workers at nice 15; next to any other busy process (a second run, a training
    # job) that made chunks 30x slower here (measured). Scoring is the job, so run at normal priority.
    os.environ.setdefault("RAY_worker_niceness", "0")
    if address:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
        return True
    ray.init(
        num_cpus=workers,
        include_dashboard=False,
        dashboard_host="127.0.0.1",
        object_store_memory=OBJECT_STORE_BYTES,
        log_to_driver=False,
        configure_logging=False,
    )
    return True


def run(identity, suite, tasks: Sequence, run_dir: Path, execution, sink, retry) -> None:
    """Run ``tasks`` on Ray actors, committing rows through ``sink`` as they arrive."""
    try:
        import ray
    except ImportError:
        raise RuntimeError("the Ray backend needs Ray: pip install 'metis-eval[ray]'") from None
    from metis_eval.runs.store import SceneRow

    started = _init(execution.address, execution.workers)
    actor_class = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(_Worker)
    spawn = lambda: actor_class.remote(identity, execution.threads, str(run_dir))  # noqa: E731
    actors = [spawn() for _ in range(execution.workers)]
    pending = collections.deque(tasks)
    running: dict = {}  # object ref -> (actor index, task)
    try:
        while pending or running:
            idle = set(range(len(actors))) - {index for index, _ in running.values()}
            for index in sorted(idle):
                if pending:
                    task = pending.popleft()
                    running[actors[index].run.remote(task)] = (index, task)
            ready, _ = ray.wait(list(running), num_returns=1)
            index, task = running.pop(ready[0])
            try:
                rows = ray.get(ready[0])
            except ray.exceptions.RayActorError as err:
                why = f"the Ray actor died running this scene ({type(err).__name__})"
                retry(identity, suite, task, why, pending, sink)
                actors[index] = spawn()
                continue
            sink([SceneRow.from_dict(d) for d in rows])
    finally:
        for actor in actors:
            ray.kill(actor)
        if started:
            ray.shutdown()
