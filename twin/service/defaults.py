"""Defaults of the live twin, one source for each: the `twin up` command and the node processes import them.

Chosen with ``benchmarks/bench_live.py`` and ``bench_inference.py`` on the project's 2-core machine.
"""

from pathlib import Path

#: bearing id when none is given: the last chunk of every key expression (``twin/state/b0``)
BEARING_ID = "b0"
#: the router's TCP port and the endpoint every node connects to without flags
HOST = "127.0.0.1"
PORT = 7447
ENDPOINT = f"tcp/{HOST}:{PORT}"
#: stream: samples per simulated second (Hz) and samples per message (20 messages/s, 50 ms of data each)
SAMPLE_RATE = 1000.0
BLOCK = 50
#: constant shaft speed of ``twin-sim`` (rpm; 0 = the stationary bearing) and of the demo, ``twin up`` (a healthy
#: bearing at 3000 rpm: cage at 0.416 of it, BPFO = Z f_c = 312 Hz for Z = 15)
SPEED_RPM = 0.0
DEMO_SPEED_RPM = 3000.0
#: largest RK4 step of the live simulator (s); at 1 kHz loads match a 1 us step to 1e-11, for half the CPU
INTEGRATOR_STEP = 2e-6
#: the live load profile repeats every PERIOD seconds; the sine profile's frequency (Hz)
PERIOD = 3.0
SINE_FREQUENCY = 2.0
#: s between a node's statistics log lines
STATS_PERIOD = 5.0
#: s the simulator waits for subscribers on state and truth before its first block
WAIT_SUBSCRIBERS = 10.0
#: the recorder's default output
RECORDING = Path("recordings/twin.rrd")
#: model the inference node serves
MODEL = "default"
#: the monitor node (twin-monitor): sliding window and health period (s of stream time), the s0 alert limit (ISO 76
#: asks for s0 >= 2 under shock loads), and its detector modes (twin.monitor.diagnosis.MODES, here for the fast --help)
MONITOR_WINDOW = 3.0
MONITOR_PERIOD = 1.0
S0_LIMIT = 2.0
DETECTOR_MODES = ("envelope", "raw", "auto")
#: a fleet (``twin up --bearings N``, ``twin-sim --bearings N``): bearing ids FLEET_PREFIX + 0 .. N-1; bearing i of N
#: runs at u_i = (i + 1/2) / N of the spread: load F0 x (FLEET_LOAD_SPREAD[0] + u_i x its width) (0.5 to 1.5 F0,
#: ascending) and shaft speed rpm x (FLEET_SPEED_SPREAD[1] - u_i x its width) (1.5 to 0.5 rpm, descending); one
#: bearing alone runs at F0 and rpm
FLEET_PREFIX = "b"
FLEET_LOAD_SPREAD = (0.5, 1.5)
FLEET_SPEED_SPREAD = (0.5, 1.5)
#: the dent of ``--dented`` (the fleet's last bearing): examples/bearing_with_dent.toml's, an outer-race dent at the
#: top (angle pi/2 rad) 1 mm long (m) and 10 um deep (m)
FLEET_DENT = {"kind": "outer", "angle": 1.5707963267948966, "length": 1e-3, "depth": 1e-5}
#: the id a fleet node (inference, recorder, monitor) announces itself under: twin/alive/<id>/<node>, twin/info/<id>
FLEET_NODE_ID = "fleet"
