"""Security: no unpickling anywhere, no network at run time, outputs stay inside the run directory."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

from metis_eval.names import safe_name
from metis_eval.recording.recorder import recording_path
from tests.reliability import netns

pytestmark = pytest.mark.slow  # started first (tests/conftest.py): long, or late in the order

PACKAGES = ("metis_eval", "agents", "scenarios", "metrics")
ROOT = Path(__file__).parents[2]


def _sources():
    for package in PACKAGES:
        yield from sorted((ROOT / package).rglob("*.py"))


def test_no_code_path_can_unpickle():
    # builtin eval/exec only: not `module.eval()` (torch's eval mode) or a method named eval
    forbidden = re.compile(
        r"\bpickle\.loads?\(|\btorch\.load\(|\bjoblib\.load\(|\bdill\.|yaml\.load\("
        r"|(?<![.\w])(?<!def )eval\(|(?<![.\w])exec\("
    )
    offenders = []
    for path in _sources():
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if forbidden.search(line) and "weights_only=True" not in line:
                offenders.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offenders, offenders


@pytest.mark.parametrize("scene_id", ["../../etc/passwd", "/abs/path", "..", "a/b\\c", "x" * 300, "\x00nul", ".hidden"])
def test_hostile_scene_ids_cannot_leave_the_run_directory(tmp_path, scene_id):
    path = recording_path(tmp_path, scene_id, "closed-loop").resolve()
    assert path.parent == tmp_path.resolve()
    assert len(path.name) < 200 and not path.name.startswith(".")
    assert "/" not in safe_name(scene_id) and "\\" not in safe_name(scene_id)


CLI_TIMEOUT_S = 120  # each command; the pair takes about 11 s on a 2-core machine
FORK_SERVER = "multiprocessing.forkserver import main"  # the command line of a worker's fork server
UNANSWERED = ("10.203.0.9", 80)  # on the namespace's veth subnet: routed out, nobody there
# Code that reaches for UNANSWERED, each where one witness of tests/reliability/netns.py must see it.
REACH_OUT = {
    # the command's own process, through Python's socket module: the audit hook and the kernel
    "python": f"""import socket
try:
    socket.create_connection({UNANSWERED!r}, timeout=0.2)
except OSError:
    pass  # nothing answers: the attempt is what counts
""",
    # a worker process forked from a fork server, as the CLI's are: the hook it inherits, and the kernel
    "worker": f"""import multiprocessing, socket
worker = multiprocessing.get_context("forkserver").Process(target=socket.create_connection, args=({UNANSWERED!r}, 0.2))
worker.start()
worker.join()
""",
    # C code (libc's connect through ctypes), which no audit hook sees: the kernel's packet count
    "c_code": f"""import ctypes, socket, struct, time
libc = ctypes.CDLL(None, use_errno=True)
fd = libc.socket(socket.AF_INET, socket.SOCK_STREAM | socket.SOCK_NONBLOCK, 0)
# struct sockaddr_in: the family in host byte order, the port and address in network order
host, port = {UNANSWERED!r}
address = struct.pack("=H", socket.AF_INET) + struct.pack("!H4s8x", port, socket.inet_aton(host))
libc.connect(fd, address, len(address))
time.sleep(0.3)  # the kernel resolves and sends while the socket lives
""",
}


def _in_namespace(root: Path, command: list[str]) -> dict:
    """``command`` from an empty folder, in a network namespace of its own (:func:`netns.run`)."""
    root.mkdir()
    # offscreen, never dummy (conftest); no *_OFFLINE switch: the code itself must stay local
    return netns.run(command, root, cwd=root, env={"SDL_VIDEODRIVER": "offscreen"}, timeout_s=CLI_TIMEOUT_S)


def _cli(root: Path, *args: str) -> dict:
    """``python -m metis_eval ARGS`` in a network namespace of its own; exit 0 or the test fails."""
    done = _in_namespace(root, [sys.executable, "-m", "metis_eval", *args])
    assert done["returncode"] == 0, f"metis-eval {args[0]}:\n{done['stdout'][-3000:]}\n{done['stderr'][-6000:]}"
    return done


def test_the_cli_reaches_for_no_network(tmp_path):
    """The real CLI scores Metis (recording on, in its worker process), then replays and re-scores the MCAP.

    Each command runs in a network namespace of its own whose outside world is routable but
    silent. Every witness must have seen nothing beyond loopback: the audit hook of every Python
    process (connect, sendto, name lookups), the socket table (nothing listening or connected
    there), and the kernel's count of packets sent toward the outside world, C code's included.
    """
    netns.skip_unless_available("the no-network check")
    run_dir = tmp_path / "run"
    scoring = ("--agent", "metis", "--mode", "pseudo", "--num-scenes", "1", "--out", str(run_dir), "--format", "json")
    score = _cli(tmp_path / "score", "score", *scoring)
    summary = json.loads(score["stdout"])
    assert summary["num_scenes"] == 1 and summary["outcomes"]["scored"] == 1, summary["outcomes"]
    (recording,) = sorted((run_dir / "recordings").glob("*.mcap"))
    replay = _cli(tmp_path / "replay", "replay", str(recording), "--rescore")
    # The hook must have been in the scene's worker process too, or it proves nothing about workers:
    # in the fork server the workers are forked from (they carry its hook, and its command line).
    assert any(FORK_SERVER in line for line in score["processes"]), score["processes"]
    for name, done in (("score", score), ("replay", replay)):
        assert not netns.reached_out(done), f"metis-eval {name} reached out:\n" + "\n".join(netns.reached_out(done))


@pytest.mark.parametrize("where", sorted(REACH_OUT))
def test_the_network_check_sees_a_process_that_reaches_out(tmp_path, where):
    """The check above would fail: an attempt toward the outside, from each place code runs, is seen."""
    netns.skip_unless_available("the no-network check")
    done = _in_namespace(tmp_path / "reach", [sys.executable, "-c", REACH_OUT[where]])
    signs = netns.reached_out(done)
    assert signs, f"an attempt from {where} went unseen"
    assert done["veth_packets"] > 0, signs  # the kernel sees every process and every language
    if where != "c_code":  # the audit hook sees Python's sockets, in whichever process
        attempts = [line for line in done["audit"] if line.endswith(f"socket.connect {UNANSWERED!r}")]
        assert attempts, done["audit"]
        forked = any(FORK_SERVER in line for line in attempts)
        assert forked == (where == "worker"), attempts


def test_starting_a_local_ray_bounds_it_and_leaves_the_driver_as_it_was(monkeypatch):
    """What ``ray.init`` is handed, and that local-only mode is undone in the driver afterwards.

    ``ray.init`` is faked, so this says nothing about privacy: that is checked on the socket table
    of a real run, ``tests/reliability/test_ray_private.py``.
    """
    import os

    ray = pytest.importorskip("ray")
    from ray._private import node, ray_constants

    from metis_eval.runs import ray_backend

    seen = {}

    def fake_init(**kwargs):
        env = {name: os.environ.get(name) for name in ray_backend.LOCAL_ONLY_ENV}
        seen.update(kwargs, env=env, cluster=ray_constants.ENABLE_RAY_CLUSTER, api=node.Node.start_api_server)

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", fake_init)
    before = ({name: os.environ.get(name) for name in ray_backend.LOCAL_ONLY_ENV}, ray_constants.ENABLE_RAY_CLUSTER)
    assert ray_backend._init(None, 2) is True
    assert seen["object_store_memory"] == ray_backend.OBJECT_STORE_BYTES and seen["num_cpus"] == 2
    assert seen["include_dashboard"] is False and seen["_node_ip_address"] == "127.0.0.1"
    assert seen["runtime_env"] == {"worker_process_setup_hook": ray_backend.SETUP_HOOK}
    assert seen["env"] == ray_backend.LOCAL_ONLY_ENV and seen["cluster"] is False
    assert seen["api"] is ray_backend._no_dashboard
    after = ({name: os.environ.get(name) for name in ray_backend.LOCAL_ONLY_ENV}, ray_constants.ENABLE_RAY_CLUSTER)
    assert after == before and node.Node.start_api_server is not ray_backend._no_dashboard


def test_text_encoders_load_only_from_local_paths(tmp_path):
    from agents.metis.checkpoint import CheckpointError
    from agents.metis.text import T5TextEncoder

    with pytest.raises((CheckpointError, FileNotFoundError, ValueError), match="local"):
        T5TextEncoder(tmp_path / "not-here", 16)
