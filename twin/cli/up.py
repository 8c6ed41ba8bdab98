"""``twin up``: the whole live twin on one machine: a Zenoh router and the four nodes as processes.

The router is a Python Zenoh session in router mode (there is no zenohd on PyPI); outside clients
connect to it like to zenohd. The simulator starts only once the inference, monitor and recorder
nodes answer on ``twin/info/<id>``, so every published block is recorded and monitored; on shutdown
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
from twin.service.node_cli import LOG_LEVELS, add_simulator_args, bearing_id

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
    g = p.add_argument_group("fleet")
    g.add_argument("--bearings", type=positive_int, default=None, metavar="N",
                   help=f"a fleet: N simulated bearings {defaults.FLEET_PREFIX}0 .. {defaults.FLEET_PREFIX}<N-1> in "
                        "one simulator process, bearing i at u = (i + 1/2)/N: load (0.5 + u) F0, shaft speed "
                        "(1.5 - u) x --speed-rpm; one inference node, one recorder (bearings/<id>/ of --record) and "
                        "one monitor process serve them all (default: the one bearing --bearing-id)")
    g.add_argument("--dented", action="store_true", help="with --bearings: the last bearing has an outer-race dent")
    g.add_argument("--per-bearing-files", action="store_true",
                   help="with --bearings: one recording per bearing, <stem>-<id>.rrd beside --record")
    g.add_argument("--sim-threads", type=positive_int, default=1, metavar="N",
                   help="with --bearings: the simulator integrates the bearings on N threads (default 1)")
    sim_actions = add_simulator_args(p)
    for a in sim_actions:
        if a.dest == "speed_rpm":  # the demo turns; twin-sim alone defaults to the stationary bearing
            a.default = defaults.DEMO_SPEED_RPM
    p.set_defaults(func=run, bearing_actions=add_bearing_args(p), simulator_actions=sim_actions)


def _node_cmd(module: str, args: argparse.Namespace, endpoint: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", module, "--connect", endpoint, "--bearing-id", args.bearing_id,
            "--log-level", args.log_level, *forwarded(args, args.bearing_actions), *extra]


def _fleet_cmd(module: str, args: argparse.Namespace, endpoint: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", module, "--connect", endpoint, "--log-level", args.log_level,
            *forwarded(args, args.bearing_actions), *extra]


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


def _fmt_fleet(info: dict[tuple[str, str], dict[str, Any]], n: int) -> str:
    """One line over the fleet: simulated time, blocks answered, worst latency, recorded, health findings."""
    sims = [d["stats"] for (b, node), d in info.items() if node == "sim"]
    per = {b: d["stats"] for (b, node), d in info.items() if node == "infer" and b != defaults.FLEET_NODE_ID}
    parts = []
    if sims:
        parts.append(f"sim {len(sims)}/{n} bearings {min(s['sim_time'] for s in sims):7.2f} s lag "
                     f"{max(s['lag_s'] for s in sims) * 1e3:5.1f} ms")
    fleet_infer = info.get((defaults.FLEET_NODE_ID, "infer"))
    if fleet_infer is not None:
        s = fleet_infer["stats"]
        p99 = max((v["lag_p99_s"] for v in per.values()), default=0.0)
        parts.append(f"infer {len(s['bearings'])} bearings {s['blocks']:>7d} blocks in {s['model_calls']} calls "
                     f"{s['graphs_per_s']:6.0f} graphs/s worst p99 {p99 * 1e3:5.1f} ms rejected {s['rejected_total']}")
    mon = info.get((defaults.FLEET_NODE_ID, "monitor"))
    if mon is not None:
        found = sorted(b for (b, node), d in info.items() if node == "monitor" and b != defaults.FLEET_NODE_ID
                       and d["stats"].get("findings"))
        parts.append(f"health {mon['stats']['published']['health']} documents, findings on: "
                     f"{', '.join(found) or 'none'}")
    viz = info.get((defaults.FLEET_NODE_ID, "viz"))
    if viz is not None:
        v = viz["stats"]
        missed = sum(sum(b["missed_blocks"].values()) for b in v["per_bearing"].values())
        parts.append(f"recorded {v['paired']:>7d} missed {missed}")
    return " | ".join(parts) if parts else "(no node answers yet)"


def fleet_table(info: dict[tuple[str, str], dict[str, Any]]) -> list[str]:
    """The final per-bearing table: speed, state blocks streamed (seen by the recorder), answered, recorded, latency,
    s0, findings (``info``
    may hold the simulator's last replies beside the others' final ones)."""
    ids = sorted({b for (b, node) in info if b != defaults.FLEET_NODE_ID}, key=lambda b: (len(b), b))
    rows = [f"{'bearing':>8s} {'rpm':>6s} {'streamed':>8s} {'answered':>8s} {'p50 ms':>7s} {'p99 ms':>7s} "
            f"{'recorded':>8s} {'missed':>6s} {'s0':>5s} findings"]
    for b in ids:
        sim, inf, viz, mon = (info.get((b, k), {}).get("stats", {}) for k in ("sim", "infer", "viz", "monitor"))
        s0 = mon.get("min_s0")
        rows.append(f"{b:>8s} {sim.get('rpm', 0):6.0f} {viz.get('blocks', {}).get('state', 0):8d} "
                    f"{inf.get('blocks', 0):8d} "
                    f"{inf.get('lag_p50_s', 0) * 1e3:7.1f} {inf.get('lag_p99_s', 0) * 1e3:7.1f} "
                    f"{viz.get('paired', 0):8d} {sum(viz.get('missed_blocks', {}).values()):6d} "
                    f"{'-' if s0 is None else f'{s0:5.2f}':>5s} {', '.join(mon.get('findings', [])) or 'none'}")
    return rows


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
        """Every node's twin/info reply, by node name (a fleet: the fleet nodes' own replies)."""
        bid = defaults.FLEET_NODE_ID if self.args.bearings else self.args.bearing_id
        return self._zenoh_io.query_info(self.router, bid, timeout=0.5)

    def fleet_info(self) -> dict[tuple[str, str], dict[str, Any]]:
        """Every node's reply on twin/info/**, by (bearing id, node)."""
        return self._zenoh_io.query_all_info(self.router, timeout=0.5)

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
            if "per_bearing" in v:  # a fleet recorder: its totals
                v = {**v, "blocks": {"state": v["blocks"]["state"]}}
            now = (v["blocks"].get("state", 0), v["paired"])
            if "monitor" in info and "per_bearing" not in info["monitor"]["stats"]:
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


def _start_fleet(twin: Twin, args: argparse.Namespace, ep: str, stop: Any) -> None:
    """The fleet's nodes: one inference node, recorder and monitor over selectors, then the fleet simulator."""
    everything = "twin/state/**"
    twin.spawn("infer", _fleet_cmd("infer_node", args, ep, "--model", args.model, "--select", everything))
    viz_extra = ["--record", str(args.record), "--select", "twin/*/**", *(["--spawn"] if args.viewer else []),
                 *(["--per-bearing-files"] if args.per_bearing_files else [])]
    twin.spawn("viz", _fleet_cmd("viz", args, ep, *viz_extra))
    twin.spawn("monitor", _fleet_cmd("monitor_node", args, ep, "--select", everything))
    twin.wait_ready({"infer", "viz", "monitor"}, stop)
    fleet_flags = ["--bearings", str(args.bearings), "--threads", str(args.sim_threads),
                   *(["--dented"] if args.dented else [])]
    twin.spawn("sim", _fleet_cmd("sim_node", args, ep, *sim_args(args), *fleet_flags))
    print(f"twin up: nodes ready; streaming {args.bearings} bearings at {args.sample_rate:g} Hz in blocks of "
          f"{args.block} (subscribe to twin/roller_loads/**, twin/health/** and twin/alerts/** on {ep}); "
          "Ctrl-C to stop", flush=True)


def run(args: argparse.Namespace) -> int:
    """Run the twin until the simulator ends, Ctrl-C or SIGTERM; 1 if a node failed."""
    from twin.service import zenoh_io

    if args.record.suffix != ".rrd":
        raise TwinError(f"--record must end in .rrd, got {args.record}")
    if not args.bearings and (args.dented or args.per_bearing_files or args.sim_threads != 1):
        raise TwinError("--dented, --per-bearing-files and --sim-threads need --bearings")
    stop = zenoh_io.stop_on_signals()
    twin = Twin(args)
    codes: dict[str, int | None] = {}
    final: dict[str, dict[str, Any]] = {}
    try:
        ep = twin.endpoint
        print(f"twin up: Zenoh router on {ep}; recording to {args.record}", flush=True)
        if args.bearings:
            _start_fleet(twin, args, ep, stop)
        else:
            twin.spawn("infer", _node_cmd("infer_node", args, ep, "--model", args.model))
            viz_extra = ["--record", str(args.record), *(["--spawn"] if args.viewer else [])]
            twin.spawn("viz", _node_cmd("viz", args, ep, *viz_extra))
            twin.spawn("monitor", _node_cmd("monitor_node", args, ep))
            twin.wait_ready({"infer", "viz", "monitor"}, stop)
            twin.spawn("sim", _node_cmd("sim_node", args, ep, *sim_args(args)))
            print(f"twin up: nodes ready; streaming {args.sample_rate:g} Hz in blocks of {args.block} at "
                  f"{args.speed_rpm:g} rpm (subscribe to twin/roller_loads/{args.bearing_id}, twin/health/"
                  f"{args.bearing_id} and twin/alerts/{args.bearing_id} on {ep}); Ctrl-C to stop",
                  flush=True)
        t0 = time.monotonic()
        sims: dict[tuple[str, str], dict[str, Any]] = {}  # a fleet's simulator replies, the last of each bearing
        while not stop.wait(args.summary_period):
            twin.check_alive()
            if args.bearings:
                got = twin.fleet_info()
                sims.update({k: v for k, v in got.items() if k[1] == "sim"})
                line = _fmt_fleet(got, args.bearings)
            else:
                line = _fmt(twin.info())
            print(f"[{time.monotonic() - t0:6.1f} s] {line}", flush=True)
            if twin.procs["sim"].poll() is not None:
                break
        if twin.procs["sim"].poll() is None:
            twin.stop_proc("sim")
        final = twin.drain()
        last = twin.fleet_info() if args.bearings else {}
        table = fleet_table({**sims, **last})
        fleet_final = _fmt_fleet(last, args.bearings or 0)
    finally:
        codes = twin.close()
    if args.bearings:
        print("twin up: per bearing:\n" + "\n".join(table))
        print(f"twin up: final: {fleet_final}")
    else:
        print(f"twin up: final: {_fmt(final)}")
    print(f"twin up: recording written to {args.record}")
    failed = {k: c for k, c in codes.items() if c not in (0, None)}
    if failed:
        print(f"twin up: error: node(s) exited with status {failed}", file=sys.stderr)
        return 1
    return 0
