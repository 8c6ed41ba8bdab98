"""`twin up` as a supervisor: refuses a busy port in one line, and takes its nodes with it even when SIGKILLed."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from livehelp import free_port, wait_for

from twin.service import node_cli


def children(pid: int) -> list[int]:
    """PIDs of the direct children of ``pid`` (Linux /proc)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(c) for c in text]
    return out


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False


def test_busy_port_is_refused_in_one_line(tmp_path):
    port = free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        r = subprocess.run([sys.executable, "-m", "twin.cli", "up", "--port", str(port), "--record",
                            str(tmp_path / "x.rrd")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and f"port {port}" in r.stderr and ".rs:" not in r.stderr, r.stderr


def test_nodes_die_with_twin_up_even_on_sigkill(tmp_path):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", "up", "--port", str(port), "--record",
                             str(tmp_path / "k.rrd")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if "nodes ready" in line or not line:
                break
        assert wait_for(lambda: len(children(proc.pid)) == 4, timeout=20)  # infer, viz, monitor and the simulator
        kids = children(proc.pid)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        assert wait_for(lambda: not any(alive(k) for k in kids), timeout=10 + 2 * node_cli.PARENT_POLL_S), \
            [k for k in kids if alive(k)]
    finally:
        if proc.poll() is None:
            proc.kill()
        for k in children(proc.pid) if proc.poll() is None else []:
            os.kill(k, signal.SIGKILL)
