"""Run a command in a network namespace of its own and report every sign that it reached out.

A test hands :func:`run` one command; it runs under ``unshare -n`` (root) in a namespace holding
loopback and a veth pair whose two ends both stay inside it, with addresses (10.203.0.1/24,
10.203.0.2/24) and a default route: a process has a machine address it could bind to and an
outside world it could try to reach (8.8.8.8, 169.254.169.254, the resolver), yet nothing there
answers. Three witnesses watch the command and every process it starts:

- a ``sitecustomize`` audit hook (``sys.addaudithook``), inherited through ``PYTHONPATH`` by every
  Python process (workers forked from their fork server, Ray's processes), records each ``connect``/``sendto``/
  ``sendmsg`` and each name lookup (``getaddrinfo``, ``gethostbyname``, ...) toward a
  non-loopback address, and logs each process it starts in;
- a monitor, this file run as a script inside the namespace, samples the namespace's socket table
  (``psutil.net_connections``) while the command runs, C code's sockets and subprocesses' included;
- the kernel counts the packets sent on the veth pair: with IPv6 off there, anything on it is a
  packet (or an ARP request) toward the outside world, whichever code or process sent it.

A test must first call :func:`skip_unless_available`, which skips, saying why, where this machine
cannot make such a namespace. ``python netns.py REPORT TIMEOUT_S -- COMMAND...`` is the monitor.
"""

from __future__ import annotations

import inspect
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

VETH = ("mev0", "mev1")
SETUP = (
    "ip link set lo up"
    " && ip link add mev0 type veth peer name mev1"
    # no IPv6 on the pair: its router solicitations and address checks would be packets nobody sent
    " && echo 1 > /proc/sys/net/ipv6/conf/mev0/disable_ipv6 && echo 1 > /proc/sys/net/ipv6/conf/mev1/disable_ipv6"
    " && ip addr add 10.203.0.1/24 dev mev0 && ip addr add 10.203.0.2/24 dev mev1"
    " && ip link set mev0 up && ip link set mev1 up"
    # an outside world to route toward (8.8.8.8, 169.254.169.254); nothing in the namespace answers
    " && ip route add default dev mev0"
)
# The socket table every 0.2 s: one sample scans every process's descriptors (15 ms on an idle
# 2-core machine, more beside a Ray), so at 0.05 s the monitor took about 28% of a core through
# the Ray privacy check. No attempt toward the outside is that short here, as nothing answers it
# (a TCP connect retransmits its SYN for seconds, a name lookup waits seconds for its reply), and
# the audit hook and the kernel's packet count see even the shortest.
SAMPLE_S = 0.2
STARTUP_S = 60  # past the command's own limit: the namespace, the monitor and its report


def outside(address) -> bool:
    """Whether ``address`` may lead off this machine: a socket address, or ``(host,)`` for a lookup.

    Loopback and ``localhost`` stay; so do a Unix socket path (not a tuple), a non-IP address
    (netlink's ``(pid, groups)``) and no host at all (``None`` or ``""``: a passive lookup).
    Any other IP address leaves, the unspecified ``0.0.0.0`` and ``::`` included (a socket bound
    there listens on every interface), and so does a host name, which resolves to wherever.

    This function's source is also the audit hook's (:data:`AUDIT_HOOK`): keep it self-contained.
    """
    import ipaddress

    if not isinstance(address, tuple | list) or not address:
        return False
    host = address[0]
    if isinstance(host, bytes):
        host = host.decode(errors="replace")
    if not isinstance(host, str):
        return False
    host = host.split("%")[0]  # an IPv6 zone
    if host in ("", "localhost"):
        return False
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return True
    if ip.version == 6 and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return not ip.is_loopback


AUDIT_HOOK = (
    '''"""Log this process, then each connect/sendto/lookup beyond loopback (tests/reliability/netns.py)."""
import os
import sys

ADDRESS_LAST = ("socket.connect", "socket.sendto", "socket.sendmsg")  # (socket, address)
HOST_FIRST = ("socket.getaddrinfo", "socket.gethostbyname", "socket.gethostbyaddr")  # (host, ...)


'''
    + inspect.getsource(outside)
    + """

def _target(event, args):
    if event in ADDRESS_LAST:
        return args[-1]
    if event in HOST_FIRST:
        return (args[0],)
    if event == "socket.getnameinfo":
        return args[0]
    return None


def _who():
    return f"pid {os.getpid()} {' '.join(getattr(sys, 'orig_argv', sys.argv))[:300]!r}"  # one line, -c code too


def _audit(event, args):
    target = _target(event, args)
    if target is not None and outside(target):
        with open(os.environ["NETNS_AUDIT_LOG"], "a") as log:
            log.write(f"{_who()}: {event} {target!r}\\n")


with open(os.environ["NETNS_PROCESS_LOG"], "a") as log:
    log.write(f"{_who()}\\n")
sys.addaudithook(_audit)
"""
)


# ---- the parent: pytest -----------------------------------------------------------------------


def skip_unless_available(check: str) -> None:
    """Skip (saying why) where this machine cannot give ``check`` a network namespace of its own."""
    pytest.importorskip("psutil")  # the monitor's socket table
    if os.geteuid() != 0:
        pytest.skip(f"{check} needs root for `unshare -n` (a network namespace of its own)")
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            pytest.skip(f"{check} needs `{tool}` to make a network namespace of its own")
    probe = subprocess.run(["unshare", "-n", "sh", "-c", SETUP], capture_output=True, text=True, timeout=30)
    if probe.returncode != 0:
        why = (probe.stderr or probe.stdout).strip()
        pytest.skip(f"cannot make a network namespace here (`unshare -n`, then `ip`): {why}")


def run(command: list[str], root: Path, *, cwd: Path, env: dict[str, str] | None = None, timeout_s: float) -> dict:
    """Run ``command`` from ``cwd`` in a network namespace of its own, watched by all three witnesses.

    Args:
        command: The program and its arguments.
        root: An empty folder for the hook and the logs (one per call).
        cwd: Where the command starts.
        env: Variables to set on top of this process's environment.
        timeout_s: How long the command may run; the monitor ends it past that.

    Returns:
        ``returncode``, ``stdout`` and ``stderr`` (its tail) of the command; ``sockets``: every
        socket the namespace held, with its processes; ``veth_packets``: how many were sent toward
        the outside world; ``audit``: the hook's lines; ``processes``: each Python process it ran in.
    """
    hook, report = root / "netns-hook", root / "netns-report.json"
    audit, processes = root / "netns-audit.log", root / "netns-processes.log"
    hook.mkdir(parents=True)
    (hook / "sitecustomize.py").write_text(AUDIT_HOOK)
    # sitecustomize runs at the start of every Python process that inherits this PYTHONPATH.
    path = os.pathsep.join(p for p in (str(hook), os.environ.get("PYTHONPATH")) if p)
    logs = {"NETNS_AUDIT_LOG": str(audit), "NETNS_PROCESS_LOG": str(processes)}
    full_env = {**os.environ, **(env or {}), "PYTHONPATH": path, **logs}
    monitor = [sys.executable, __file__, str(report), str(timeout_s), "--", *command]
    launch = ["unshare", "-n", "sh", "-c", f'{SETUP} && exec "$0" "$@"', *monitor]
    done = subprocess.run(launch, cwd=cwd, env=full_env, capture_output=True, text=True, timeout=timeout_s + STARTUP_S)
    assert done.returncode == 0, f"the namespace or its monitor failed:\n{done.stdout[-3000:]}\n{done.stderr[-6000:]}"
    result = json.loads(report.read_text())
    result["audit"] = audit.read_text().splitlines() if audit.exists() else []
    result["processes"] = processes.read_text().splitlines() if processes.exists() else []
    return result


def table(sockets: list[dict]) -> str:
    """The sampled sockets, one a line, for an assertion's message."""
    return "\n".join(f"{s['proto']} {s['status']} {s['laddr']} -> {s['raddr']} {s['processes']}" for s in sockets)


def listening(sockets: list[dict]) -> list[dict]:
    """The sockets that wait for others: TCP in ``LISTEN``, UDP with no peer."""
    return [s for s in sockets if s["status"] == "LISTEN" or (s["proto"] == "udp" and not s["raddr"])]


def reached_out(result: dict) -> list[str]:
    """Every sign in :func:`run`'s result that the command reached, or offered itself, beyond loopback."""
    signs = [f"audit hook: {line}" for line in result["audit"]]
    signs += [f"listening: {table([s])}" for s in listening(result["sockets"]) if outside(s["laddr"])]
    signs += [f"connection: {table([s])}" for s in result["sockets"] if s["raddr"] and outside(s["raddr"])]
    if result["veth_packets"]:
        signs.append(f"kernel: {result['veth_packets']} packets sent toward the outside world (the veth pair)")
    return signs


# ---- the monitor: this file run as a script inside the namespace -------------------------------


def _address(address) -> list:
    return [address.ip, address.port] if address else []


def _process_name(psutil, pid: int | None) -> str:
    if pid is None:
        return "(no process)"
    try:
        return psutil.Process(pid).name()
    except psutil.Error:
        return "(exited)"


def _sample(seen: dict, stop: threading.Event) -> None:
    """Every socket of the namespace (so every socket of the command) until ``stop``, with its processes."""
    import psutil

    while True:
        for conn in psutil.net_connections(kind="inet"):
            proto = "udp" if conn.type == socket.SOCK_DGRAM else "tcp"
            key = (proto, conn.status, *map(json.dumps, (_address(conn.laddr), _address(conn.raddr))))
            seen.setdefault(key, set()).add(_process_name(psutil, conn.pid))
        if stop.wait(SAMPLE_S):
            return


def _veth_packets() -> int:
    """Packets sent so far on the veth pair, from this namespace's ``/proc/net/dev`` (``/sys`` shows the host's)."""
    total = 0
    for line in Path("/proc/net/dev").read_text().splitlines()[2:]:
        name, counters = line.split(":", 1)
        if name.strip() in VETH:
            total += int(counters.split()[9])  # the transmit side's packets
    return total


def _monitor(report: Path, timeout_s: float, command: list[str]) -> None:
    """Run ``command`` while sampling the socket table and counting veth packets; write the report."""
    seen: dict = {}
    stop = threading.Event()
    sampler = threading.Thread(target=_sample, args=(seen, stop), daemon=True)
    before = _veth_packets()
    sampler.start()
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s)
    finally:
        stop.set()
        sampler.join()
    sockets = [
        {"proto": p, "status": s, "laddr": json.loads(la), "raddr": json.loads(ra), "processes": sorted(names)}
        for (p, s, la, ra), names in sorted(seen.items())
    ]
    result = {"returncode": done.returncode, "stdout": done.stdout, "stderr": done.stderr[-20000:]}
    report.write_text(json.dumps({**result, "sockets": sockets, "veth_packets": _veth_packets() - before}, indent=1))


if __name__ == "__main__":
    _monitor(Path(sys.argv[1]), float(sys.argv[2]), sys.argv[4:])
