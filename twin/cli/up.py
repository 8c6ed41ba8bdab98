"""``twin up``: the whole live twin on one machine: a Zenoh router and the four nodes as processes.

The router is a Python Zenoh session in router mode (there is no zenohd on PyPI); outside clients
connect to it like to zenohd. All four nodes start at once; the simulator publishes its first block only
once the inference, monitor and recorder nodes' liveliness tokens are visible (each declares it after its
subscriptions), so every published block is recorded and monitored; on shutdown
the simulator stops first and the others drain before they are told to stop (the recorder last, so it
records the monitor's last documents).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from twin.argtypes import add_bearing_args, forwarded, positive_float, positive_int
from twin.errors import TwinError
from twin.service import defaults
from twin.service.node_cli import LOG_LEVELS, add_payload_arg, add_recorder_rate_args, add_simulator_args, bearing_id

READY_TIMEOUT = 90.0  # s for the inference node to import torch and load the model
DRAIN_TIMEOUT = 15.0  # s for the recorder to pair the last blocks after the simulator stopped
STOP_TIMEOUT = 20.0  # s a node gets to flush and exit after SIGTERM before it is killed
#: s between the router's polls of the nodes' twin/info while waiting or draining
READY_POLL = 0.2
DRAIN_POLL = 0.3


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``up`` subcommand: its own flags plus the simulator's, forwarded to the simulator process."""
    p = sub.add_parser("up", help="run the live twin: Zenoh router, simulator, inference, monitor and recorder",
                       description="Start a Zenoh router on tcp/127.0.0.1:PORT and the simulator, inference, "
                                   "condition-monitoring and recorder nodes as processes; print a live summary; "
                                   "stop cleanly on Ctrl-C, SIGTERM or after --duration, leaving a Rerun recording "
                                   "(with the monitor's health and alerts). The load-profile and "
                                   "stream flags are twin-sim's own, passed on to it; the demo's shaft turns at "
                                   f"{defaults.DEMO_SPEED_RPM:g} rpm unless --speed-rpm says otherwise.")
    p.add_argument("--record", type=Path, default=defaults.RECORDING, metavar="PATH",
                   help=f"Rerun recording to write (default {defaults.RECORDING})")
    p.add_argument("--port", type=positive_int, default=defaults.PORT,
                   help=f"router TCP port on {defaults.HOST} (default {defaults.PORT})")
    p.add_argument("--bearing-id", type=bearing_id, default=defaults.BEARING_ID,
                   help=f"bearing id (default {defaults.BEARING_ID})")
    p.add_argument("--model", default=defaults.MODEL, help="model for the inference node (default: shipped model)")
    p.add_argument("--viewer", action="store_true", help="also spawn a live Rerun viewer")
    p.add_argument("--summary-period", type=positive_float, default=1.0, metavar="S",
                   help="seconds between summary lines (default 1)")
    p.add_argument("--log-level", choices=LOG_LEVELS, default="warning",
                   help="log level of the nodes (default warning)")
    add_payload_arg(p)  # passed on to the simulator and the inference node
    recorder_actions = add_recorder_rate_args(p)  # passed on to the recorder
    sim_actions = add_simulator_args(p)
    for a in sim_actions:
        if a.dest == "speed_rpm":  # the demo turns; twin-sim alone defaults to the stationary bearing
            a.default = defaults.DEMO_SPEED_RPM
    p.set_defaults(func=run, bearing_actions=add_bearing_args(p), simulator_actions=sim_actions,
                   recorder_actions=recorder_actions)


def _node_cmd(module: str, args: argparse.Namespace, endpoint: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", module, "--connect", endpoint, "--bearing-id", args.bearing_id,
            "--log-level", args.log_level, *forwarded(args, args.bearing_actions), *extra]


def sim_args(args: argparse.Namespace) -> list[str]:
    """twin-sim's flags from ``twin up``'s: the ones given, and always the shaft speed (its default differs)."""
    others = [a for a in args.simulator_actions if a.dest != "speed_rpm"]
    return [*forwarded(args, others), "--speed-rpm", repr(float(args.speed_rpm))]


def _fmt(info: dict[str, dict[str, Any]]) -> str:
    parts = []
    if "sim" in info:
        s = info["sim"]["stats"]
        parts.append(f"sim {s['sim_time']:7.2f} s {s['samples']:>8d} samples {s['rpm']:5.0f} rpm "
                     f"lag {s['lag_s'] * 1e3:5.1f} ms")
    if "infer" in info:
        s = info["infer"]["stats"]
        parts.append(f"infer {s['blocks']:>6d} blocks {s['graphs_per_s']:6.0f} graphs/s "
                     f"latency p50 {s['lag_p50_s'] * 1e3:5.1f} p99 {s['lag_p99_s'] * 1e3:5.1f} ms "
                     f"rejected {s['rejected_total']}")
    if "monitor" in info:
        s = info["monitor"]["stats"]
        s0 = s["min_s0"]
        parts.append(f"health s0 {'-' if s0 is None else f'{s0:.2f}'} findings: "
                     f"{', '.join(s['findings']) or ('none' if s['detector'] not in (None, 'none') else '-')}")
    if "viz" in info:
        s = info["viz"]["stats"]
        err = s["error_median_loaded_pct"]
        missed = sum(s["missed_blocks"].values())
        parts.append(f"recorded {s['paired']:>6d} missed {missed} error {'-' if err is None else f'{err:.2f}'} %")
    return " | ".join(parts) if parts else "(no node answers yet)"


class Twin:
    """The router session plus the node processes, with orderly start and stop."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        from twin.service import zenoh_io

        self.endpoint = f"tcp/{defaults.HOST}:{args.port}"
        self.procs: dict[str, subprocess.Popen] = {}
        self._zenoh_io = zenoh_io
        try:
            self.router = zenoh_io.open_session(zenoh_io.router_options(args.port))
        except TwinError as exc:
            raise TwinError(f"cannot start the Zenoh router on {self.endpoint} (port in use?): {exc}") from exc

    def spawn(self, name: str, cmd: list[str]) -> None:
        """Start a node process in its own session (Ctrl-C reaches only `twin up`)."""
        self.procs[name] = subprocess.Popen(cmd, start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def info(self) -> dict[str, dict[str, Any]]:
        """Every node's twin/info reply, by node name."""
        return self._zenoh_io.query_info(self.router, self.args.bearing_id, timeout=0.5)

    def check_alive(self) -> None:
        """TwinError if the inference, monitor or recorder node has exited."""
        for name, p in self.procs.items():
            if name != "sim" and p.poll() is not None:
                raise TwinError(f"the {name} node exited with status {p.returncode} (see its messages above)")

    def wait_ready(self, names: set[str], stop: Any) -> None:
        """Block until the named nodes answer on twin/info (TwinError after READY_TIMEOUT)."""
        deadline = time.monotonic() + READY_TIMEOUT
        while True:
            if stop.is_set():
                raise KeyboardInterrupt
            self.check_alive()
            if names <= set(self.info()):
                return
            if time.monotonic() > deadline:
                raise TwinError(f"nodes {sorted(names)} did not come up within {READY_TIMEOUT:.0f} s")
            time.sleep(READY_POLL)

    def drain(self) -> dict[str, dict[str, Any]]:
        """Wait until the recorder and the monitor have paired every state block they received (or a timeout)."""
        deadline = time.monotonic() + DRAIN_TIMEOUT
        last: tuple = ()
        info: dict[str, dict[str, Any]] = {}
        while time.monotonic() < deadline:
            info = self.info()
            if "viz" not in info:
                break
            v = info["viz"]["stats"]
            now = (v["blocks"].get("state", 0), v["paired"])
            if "monitor" in info:
                m = info["monitor"]["stats"]
                now += (m["received"]["state"], m["paired"])
            if all(now[i] == now[i + 1] for i in range(0, len(now), 2)) and now == last:
                break
            last = now
            time.sleep(DRAIN_POLL)
        return info

    def stop_proc(self, name: str) -> int | None:
        """SIGTERM a node, kill it after STOP_TIMEOUT; returns its exit status."""
        p = self.procs.get(name)
        if p is None:
            return None
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                print(f"twin up: {name} node did not stop in {STOP_TIMEOUT:.0f} s; killing it", file=sys.stderr)
                p.kill()
                p.wait()
        return p.returncode

    def close(self) -> dict[str, int | None]:
        """Stop the nodes (simulator first) and the router; returns their exit statuses."""
        codes = {name: self.stop_proc(name) for name in ("sim", "infer", "monitor", "viz")}
        self.router.close()
        return codes


def run(args: argparse.Namespace) -> int:
    """Run the twin until the simulator ends, Ctrl-C or SIGTERM; 1 if a node failed."""
    from twin.service import zenoh_io

    if args.record.suffix != ".rrd":
        raise TwinError(f"--record must end in .rrd, got {args.record}")
    stop = zenoh_io.stop_on_signals()
    twin = Twin(args)
    codes: dict[str, int | None] = {}
    final: dict[str, dict[str, Any]] = {}
    try:
        ep = twin.endpoint
        print(f"twin up: Zenoh router on {ep}; recording to {args.record}", flush=True)
        twin.spawn("infer", _node_cmd("infer_node", args, ep, "--model", args.model, "--payload", args.payload))
        viz_extra = ["--record", str(args.record), *(["--spawn"] if args.viewer else []),
                     *forwarded(args, args.recorder_actions)]
        twin.spawn("viz", _node_cmd("viz", args, ep, *viz_extra))
        twin.spawn("monitor", _node_cmd("monitor_node", args, ep))
        # the simulator starts with the others (its imports and kernel load overlap theirs) and waits for their
        # liveliness tokens before its first block
        wait = [] if args.wait_subscribers != defaults.WAIT_SUBSCRIBERS else ["--wait-subscribers", repr(READY_TIMEOUT)]
        twin.spawn("sim", _node_cmd("sim_node", args, ep, *sim_args(args), "--payload", args.payload,
                                    "--wait-nodes", "infer,viz,monitor", *wait))
        twin.wait_ready({"infer", "viz", "monitor"}, stop)
        print(f"twin up: nodes ready; streaming {args.sample_rate:g} Hz in blocks of {args.block} at "
              f"{args.speed_rpm:g} rpm (subscribe to twin/roller_loads/{args.bearing_id}, twin/health/"
              f"{args.bearing_id} and twin/alerts/{args.bearing_id} on {ep}); Ctrl-C to stop",
              flush=True)
        t0 = time.monotonic()
        while not stop.wait(args.summary_period):
            twin.check_alive()
            print(f"[{time.monotonic() - t0:6.1f} s] {_fmt(twin.info())}", flush=True)
            if twin.procs["sim"].poll() is not None:
                break
        if twin.procs["sim"].poll() is None:
            twin.stop_proc("sim")
        final = twin.drain()
    finally:
        codes = twin.close()
    print(f"twin up: final: {_fmt(final)}")
    print(f"twin up: recording written to {args.record}")
    failed = {k: c for k, c in codes.items() if c not in (0, None)}
    if failed:
        print(f"twin up: error: node(s) exited with status {failed}", file=sys.stderr)
        return 1
    return 0
