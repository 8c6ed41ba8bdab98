"""The simulator node: physics as a stand-in for sensors, publishing state and truth blocks."""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from twin.config import BearingConfig
from twin.errors import TwinError
from twin.physics.contact import RPM
from twin.physics.paper import DEFAULT_LOAD
from twin.physics.profiles import PROFILES, LoadProfile, shaft_speeds
from twin.physics.sensors import SensorSpec, measure, true_channels
from twin.physics.simulator import Simulator, check_dent_resolution
from twin.service import defaults, wire, zenoh_io
from twin.service.auth import Authenticator
from twin.service.node import NodeRuntime, Ticker

log = logging.getLogger("twin.sim")
#: s between the simulator's looks for the liveliness tokens of ``SimSettings.wait_nodes``
NODE_POLL = 0.05


@dataclass(frozen=True)
class SimSettings:
    """What the simulator plays: load profile, shaft speed, pacing and blocking.

    ``period_s`` is the profile's cycle in seconds (the paper profile's steps sit at 1/3 and 2/3
    of it); ``shaft_speed`` (rad/s, >= 0, counter-clockwise) is the inner ring's constant speed,
    reached linearly from 0 over the first ``run_up_s`` simulated seconds (0 = from the start);
    ``speed`` 1 is real time, 0 as fast as possible; ``duration`` (simulated seconds, None =
    forever) ends the stream after whole blocks.
    """

    bearing_id: str = defaults.BEARING_ID
    profile: str = "paper"
    load: float = DEFAULT_LOAD
    period_s: float = defaults.PERIOD
    frequency: float = defaults.SINE_FREQUENCY
    shaft_speed: float = defaults.SPEED_RPM * RPM
    run_up_s: float = 0.0
    speed: float = 1.0
    block: int = defaults.BLOCK
    duration: float | None = None
    stats_period: float = defaults.STATS_PERIOD
    #: s to wait for a subscriber on state and truth before the first block (0 = start at once)
    wait_subscribers: float = defaults.WAIT_SUBSCRIBERS
    #: the sensors whose readings the state blocks carry (noise continuous across blocks: keyed by sample index)
    sensors: SensorSpec = SensorSpec()
    #: format of the published blocks (twin.service.wire.PAYLOAD_FORMATS)
    payload: str = defaults.PAYLOAD
    #: nodes (of twin.service.wire.NODES) whose liveliness tokens must be visible before the first block, within
    #: ``wait_subscribers`` s (``twin up`` starts every process at once and lets the simulator wait for the others)
    wait_nodes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise TwinError(f"unknown load profile {self.profile!r}; choose one of {', '.join(PROFILES)}")
        if not 1 <= self.block <= wire.MAX_BLOCK_SAMPLES:
            raise TwinError(f"block must be 1..{wire.MAX_BLOCK_SAMPLES} samples, got {self.block}")
        if not self.speed >= 0:
            raise TwinError(f"speed must be >= 0, got {self.speed}")
        if not (math.isfinite(self.shaft_speed) and self.shaft_speed >= 0):
            raise TwinError(f"shaft speed must be finite and >= 0 rad/s, got {self.shaft_speed}")
        if not (math.isfinite(self.run_up_s) and self.run_up_s >= 0):
            raise TwinError(f"run-up must be finite and >= 0 s, got {self.run_up_s}")
        if not self.period_s > 0:
            raise TwinError(f"period must be > 0 s, got {self.period_s}")
        if self.duration is not None and not self.duration > 0:
            raise TwinError(f"duration must be > 0 s, got {self.duration}")
        if self.payload not in wire.PAYLOAD_FORMATS:
            raise TwinError(f"payload must be one of {', '.join(wire.PAYLOAD_FORMATS)}, got {self.payload!r}")
        unknown = sorted(set(self.wait_nodes) - set(wire.NODES))
        if unknown:
            raise TwinError(f"wait_nodes: unknown node(s) {', '.join(unknown)}; choose from {', '.join(wire.NODES)}")
        if not self.wait_subscribers >= 0:
            raise TwinError(f"wait_subscribers must be >= 0 s, got {self.wait_subscribers}")

    def load_profile(self, cfg: BearingConfig) -> LoadProfile:
        """The repeating LoadProfile at the bearing's sample rate."""
        samples = max(1, round(self.period_s / cfg.sample_period))
        return LoadProfile(self.profile, self.load, period_samples=samples, frequency=self.frequency, repeat=True)

    def shaft_speeds(self, start: int, n: int, sample_period: float) -> np.ndarray:
        """Shaft speed (rad/s) of samples ``start`` .. ``start + n - 1``: the run-up ramp, then constant."""
        return shaft_speeds(start, n, sample_period, self.shaft_speed, self.run_up_s)

    def blocks(self, cfg: BearingConfig) -> int | None:
        """Number of blocks to publish (None = endless)."""
        if self.duration is None:
            return None
        return max(1, round(self.duration / (cfg.sample_period * self.block)))


class SimNode:
    """Integrates block after block at the shaft speed, paces them to wall-clock time and publishes state + truth.

    A configuration whose defects the integrator step cannot resolve at the top shaft speed is
    refused here (StabilityError), before anything is published.
    """

    def __init__(self, session: zenoh.Session, cfg: BearingConfig, settings: SimSettings,
                 auth: Authenticator | None = None, cache_blocks: int = defaults.CACHE_BLOCKS):
        self.session, self.cfg, self.s = session, cfg, settings
        self.cache_blocks = cache_blocks  # blocks of state and truth kept for subscribers that recover them
        self.auth = auth or Authenticator()  # signs every state and truth block (no-op without a key)
        self.profile = settings.load_profile(cfg)
        check_dent_resolution(cfg, settings.shaft_speed)
        self.sim = Simulator(cfg, max_load=self.profile.max_load())
        self.shaft_speed = 0.0  # rad/s of the last published sample
        Simulator(cfg).advance(np.zeros((1, 2)))  # JIT / cache load now, not inside the paced loop
        self.seq = 0
        #: this run's random stream id, carried by every state and truth block (a restart is a new one)
        self.stream = wire.new_stream_id()
        self.lag = 0.0  # s of simulated time the stream is behind wall clock x speed
        self.started = time.time()
        self._lock = threading.Lock()

    def stats(self) -> dict[str, Any]:
        """Live counters: blocks and samples published, simulated time (s), lag behind wall clock (s), the shaft
        speed of the last published sample (``rpm``; ``target_rpm`` after the run-up), uptime (s)."""
        with self._lock:
            return {"blocks": self.seq, "samples": self.seq * self.s.block, "sim_time": self.seq * self.s.block *
                    self.cfg.sample_period, "lag_s": self.lag, "speed": self.s.speed, "block": self.s.block,
                    "sample_rate": 1.0 / self.cfg.sample_period, "profile": self.s.profile,
                    "rpm": self.shaft_speed / RPM, "target_rpm": self.s.shaft_speed / RPM, "stream": self.stream,
                    "authenticated": self.auth.enabled,
                    "uptime_s": time.time() - self.started}

    def _info(self) -> bytes:
        return wire.info_payload("sim", self.s.bearing_id, self.cfg, None, self.stats())

    def _wait_for_nodes(self, stop: threading.Event, deadline: float) -> None:
        """Until the liveliness tokens of ``wait_nodes`` are visible (a node declares its token after its
        subscriptions), ``deadline`` (monotonic s) or ``stop``."""
        want = set(self.s.wait_nodes)
        prefix = wire.liveliness_key(self.s.wait_nodes[0], self.s.bearing_id).rsplit("/", 1)[0]
        while not stop.is_set():
            seen = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in self.session.liveliness().get(
                f"{prefix}/*", timeout=NODE_POLL) if r.ok is not None}
            if want <= seen:
                return
            if time.monotonic() >= deadline:
                log.warning("node(s) %s not up after %.0f s; publishing anyway", ", ".join(sorted(want - seen)),
                            self.s.wait_subscribers)
                return
            stop.wait(NODE_POLL)

    def _wait_for_subscribers(self, pubs: tuple[zenoh.Publisher, ...], stop: threading.Event) -> None:
        """Routes to subscribers take a moment after a session opens; blocks sent before are lost."""
        deadline = time.monotonic() + self.s.wait_subscribers
        if self.s.wait_nodes and self.s.wait_subscribers > 0:
            self._wait_for_nodes(stop, deadline)
        while not all(p.matching_status.matching for p in pubs):
            if time.monotonic() >= deadline:
                if self.s.wait_subscribers > 0:
                    log.warning("no subscriber on state and truth after %.0f s; publishing anyway",
                                self.s.wait_subscribers)
                return
            if stop.wait(0.01):
                return

    def run(self, stop: threading.Event) -> int:
        """Publish until ``stop`` is set or ``duration`` is reached; returns the blocks published."""
        bid, n = self.s.bearing_id, self.s.block
        with NodeRuntime(self.session, "sim", bid, self._info, publishes=("state", "truth"), auth=self.auth,
                         cache_blocks=self.cache_blocks) as rt:
            pub_state, pub_truth = rt.publisher("state"), rt.publisher("truth")
            binary, enc = self.s.payload == "binary", zenoh_io.payload_encoding(self.s.payload)
            total = self.s.blocks(self.cfg)
            self._wait_for_subscribers((pub_state, pub_truth), stop)
            ss = self.s.sensors
            log.info("sensors: probes %g m, accelerometers %g m/s^2, load cell %g N (seed %d)", ss.noise_pos,
                     ss.noise_acc, ss.noise_force, ss.seed)
            log.info("publishing %s blocks of %d samples at %.6g Hz on stream %s (%s, F0 = %g N, %g rpm%s, speed %g)",
                     "endless" if total is None else total, n, 1 / self.cfg.sample_period, self.stream,
                     self.s.profile,
                     self.s.load, self.s.shaft_speed / RPM,
                     f" after a {self.s.run_up_s:g} s run-up" if self.s.run_up_s > 0 else "", self.s.speed)
            t_start = time.monotonic()
            stats_tick = Ticker(self.s.stats_period, start=t_start)
            while not stop.is_set() and (total is None or self.seq < total):
                first = self.sim.sample
                f = self.profile.forces(first, n, self.cfg.sample_period)
                block = self.sim.advance(f, self.s.shaft_speeds(self.sim.sample, n, self.cfg.sample_period))
                sim_end = self.sim.sample * self.cfg.sample_period  # the block is "measured" by then
                if self.s.speed > 0:
                    wait = t_start + sim_end / self.s.speed - time.monotonic()
                    if wait > 0 and stop.wait(wait):
                        break
                now = time.time()
                meas = measure(self.s.sensors, true_channels(self.cfg, block.ir_pos, block.or_pos, block.ir_force,
                                                             block.or_force, block.f_ext), start=first)
                state = wire.state_message(bid, self.seq, self.cfg, block, meas, sent=now, stream=self.stream)
                pub_state.put(wire.encode(state, binary=binary), encoding=enc)
                pub_truth.put(wire.encode(wire.truth_message(state, block, sent=now), binary=binary), encoding=enc)
                with self._lock:
                    self.seq += 1
                    self.shaft_speed = float(block.shaft_speed[-1])
                    if self.s.speed > 0:
                        self.lag = max(0.0, (time.monotonic() - t_start) * self.s.speed - sim_end)
                if stats_tick.due():
                    st = self.stats()
                    log.info("published %d blocks, sim time %.3f s, %.0f rpm, lag %.1f ms",
                             st["blocks"], st["sim_time"], st["rpm"], st["lag_s"] * 1e3)
        log.info("stopped after %d blocks (%d samples)", self.seq, self.seq * n)
        return self.seq
