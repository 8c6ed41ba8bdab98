"""The wire contract of the live twin: key expressions, message schemas, strict encode/decode.

This is the only module that knows the message format. One message carries a block of ``n``
consecutive samples of one bearing, as JSON (encoding ``application/json``), SI units:

==================  ===============================  ==============================================
key expression      schema                           arrays
==================  ===============================  ==============================================
twin/state/<id>     twin.state.v3                    measured: ir_pos, or_pos, ir_acc, or_acc, f_ext
                                                     (n x 2); exact encoder: shaft_speed, cage_angle (n),
                                                     roller_angles (n x Z)
twin/truth/<id>     twin.truth.v3                    roller_loads (n x Z), ir_force, or_force, exact
                                                     ir_pos, ir_vel, or_pos, or_vel (n x 2)
twin/roller_loads/  twin.roller_loads.v3             roller_loads (n x Z), contact_forces (n x Z x 2),
<id>                                                 model
twin/ring_forces/   twin.ring_forces.v3              ir_force, or_force, and the estimated ring centres
<id>                                                 the model was fed, ir_pos, or_pos (n x 2); model
twin/info/<id>      twin.info.v3 (queryable reply)   node, config, model card, stats
twin/health/<id>    twin.health.v3                   condition of the last window (monitor node): stress,
                                                     s0, load, life, characteristic frequencies, findings,
                                                     the analysed spectrum (:data:`HEALTH_SCHEMA`)
twin/alerts/<id>    twin.alerts.v3                   one event when s0 falls below its limit or a finding
                                                     appears, and when either clears (:data:`ALERT_SCHEMA`)
(Zenoh attachment   ``twin-hmac-sha256:<64 hex>``    HMAC-SHA256(run key, key expression + NUL +
of each message                                      payload bytes), when the sender holds the run's
above)                                               key (:mod:`twin.service.auth`; not in the schemas)
==================  ===============================  ==============================================

Version 3 gave every data message a ``stream`` id: 16 lower-case hex digits drawn at
random by each simulator run (:func:`new_stream_id`), repeated by its truth and the predictions answering it. A new
stream id is a sender restart; on one stream id ``seq`` only goes up (a ``seq`` back to 0 is ``out_of_order_seq``).
Messages may carry an HMAC as their Zenoh attachment (:mod:`twin.service.auth`): not part of the payload, so the
schemas are unchanged by it.

Version 3 also made the state block what a rig measures: the probes' ring positions, the
accelerometers' ring accelerations (``ir_acc``, ``or_acc``, m/s^2: net force / mass) and the load cell's
``f_ext``, all noisy (:mod:`twin.physics.sensors`), with the exact encoder arrays; ring velocities are not
measured and were removed from the state block (``ir_vel``/``or_vel`` there are ``bad_field``). The exact
ring positions and velocities moved to the truth block; ring_forces gained the estimated ring centres the
model was fed (the inference node's state estimate), so a recording can show measured vs estimated vs true.

=============  =============================================  ===========================================
kind           v2                                             v3
=============  =============================================  ===========================================
state          ir_pos, ir_vel, or_pos, or_vel, f_ext (exact)  ir_pos, or_pos, ir_acc, or_acc, f_ext
                                                              (measured); no velocities
truth          roller_loads, ir_force, or_force               + ir_pos, ir_vel, or_pos, or_vel (exact)
ring_forces    ir_force, or_force, model                      + ir_pos, or_pos (estimated)
=============  =============================================  ===========================================

Version 2 (the rotating bearing) gave every state block its per-sample shaft speed (rad/s), cage
angle and roller angles (rad, accumulated from 0 at the start of the stream, not wrapped); a
roller angle must equal the configuration's angle plus the cage angle. Messages of another version
are rejected as ``unknown_schema``.

Every data message also has ``schema``, ``bearing_id``, ``stream`` (the run's random id), ``seq``
(block counter, 0 at stream start), ``t0`` (time of the first sample, s), ``dt`` (sample period,
s), ``n`` and optionally ``sent`` (wall-clock publish time, s since the UNIX epoch, for latency
measurements). Truth and predictions repeat the ``stream``, ``seq``, ``t0`` and ``n`` of the state
block they belong to, so clients pair by ``(stream, seq)``.

A fleet node (:mod:`twin.service.fleet`: one node over a selector such as ``twin/state/**``) uses the same
messages; it adds the reject reasons ``unknown_config`` and ``too_many_bearings`` (:data:`REASONS`) and answers
``twin/info/<name>`` for itself (stats with the totals and ``bearings``) besides ``twin/info/<id>`` per bearing.

Health and alerts are documents, not sample blocks: they are defined here as JSON Schemas (the subset
:func:`check_document` enforces: types, enums, bounds, lengths, required and no extra fields) and
validated as strictly as the blocks (:func:`encode_document`, :func:`decode_document`).

Binary payloads (``encode(msg, binary=True)``, what the nodes publish by default; ``--payload json`` for JSON,
``twin.service.defaults.PAYLOAD``): the same fields, names,
units and validation, with the arrays as raw little-endian float64 instead of JSON lists, declared with
the Zenoh encoding :data:`BINARY_ENCODING`. Layout: the 4 bytes :data:`BINARY_MAGIC`, a little-endian
uint32 ``H``, ``H`` bytes of a JSON header (the JSON message's fields without the arrays, plus
``"arrays"``: each array's name and shape in the kind's order, e.g. ``[["ir_pos", [n, 2]], ...]``,
space-padded so the data starts 8-byte aligned), then the arrays' data back to back, C order.
:func:`decode` takes either form (a JSON payload cannot start with the magic); a binary payload whose
header or byte count disagrees with its shapes is rejected (``malformed_json`` for the header,
``bad_shape`` for the sizes), and NaN/inf in its data is ``non_finite`` as in JSON. A client needs a JSON
parser for the header and a way to view bytes as float64 (the README's ten-line ``read`` with numpy).

Decoding never trusts the sender: a bad payload raises :class:`WireError` whose ``reason`` names
the class of fault, so a node can count rejects per reason and carry on (counting and sequence
tracking live in :mod:`twin.service.stream`; the JSON Schema files in ``twin/schemas/`` are
generated from this module by :mod:`twin.service.schemas`). A JSON block's arrays are read by simdjson
straight into float64 arrays, each checked against its own text for a rectangular shape; whatever that
path does not decide alone (ragged or odd arrays, duplicate keys, a backslash, numbers out of range,
bad JSON) is parsed again by orjson, which decides and words the error, so a payload gets the same answer
either way.
"""

from __future__ import annotations

import functools
import math
import re
import secrets
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson
import simdjson

from twin.config import BearingConfig
from twin.errors import TwinError
from twin.physics.sensors import true_channels

#: data message kinds, each published on ``twin/<kind>/<bearing_id>``
KINDS = ("state", "truth", "roller_loads", "ring_forces")
PREDICTION_KINDS = ("roller_loads", "ring_forces")
#: version of the whole contract: every schema id ends in ``.v<VERSION>``
VERSION = 3
ENCODING = "application/json"
#: the binary payload option (see the module docstring): first 4 bytes, Zenoh encoding, payload formats
BINARY_MAGIC = b"TWB1"
BINARY_ENCODING = "application/octet-stream;twin.binary.v1"
PAYLOAD_FORMATS = ("json", "binary")
#: bytes before a binary payload's header: the magic and the uint32 header length
_BINARY_PREFIX = 8
#: largest accepted payload; bigger messages are rejected before parsing (memory safety)
MAX_PAYLOAD_BYTES = 8 * 1024 * 1024
MAX_BLOCK_SAMPLES = 10_000
#: default per-node block limit (samples): a receiving node rejects bigger blocks as ``too_many_samples`` (a block of
#: MAX_BLOCK_SAMPLES stalls inference for seconds); the simulator's default block is 50
NODE_MAX_BLOCK = 2000
#: largest accepted |t0| (s): about 115 days of stream (Rerun's nanosecond timeline and float64 sample times stay
#: exact far beyond it); larger is rejected as ``bad_time``
MAX_T0 = 1e7
#: a block's dt must equal the receiving node's configured sample period (or the stream's, see
#: twin.service.stream.SeqTracker) within this relative tolerance
DT_RTOL = 1e-6
#: accepted sample periods (s): 1 ns to 1 s, else ``bad_time``
MIN_DT, MAX_DT = 1e-9, 1.0
MAX_ROLLERS = 256
#: the nodes (``supervisor``: ``twin up`` itself, answering twin/info with its restarts and segments)
NODES = ("sim", "infer", "viz", "monitor", "supervisor")
#: document kinds the monitor node publishes on ``twin/<kind>/<bearing_id>``: one health document per evaluation,
#: one alert per event (not sample blocks: no ``seq`` pairing with the state stream)
MONITOR_KINDS = ("health", "alerts")
#: a bearing id: one key-expression chunk
ID_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"
_ID_RE = re.compile(ID_PATTERN)
#: fields every data message carries besides its arrays (and the optional ``sent`` and ``model``)
HEADER = ("schema", "bearing_id", "stream", "seq", "t0", "dt", "n")
#: a stream id: 16 lower-case hex digits (64 random bits), drawn by each simulator run
STREAM_PATTERN = r"^[0-9a-f]{16}$"
_STREAM_RE = re.compile(STREAM_PATTERN)
#: the stream id of fixed replays and tests (a simulator draws its own with :func:`new_stream_id`)
REPLAY_STREAM = "0" * 16

#: shape codes: "n" = (n,), "n2" = (n, 2), "nz" = (n, Z), "nz2" = (n, Z, 2)
SHAPE_DOC = {"n": "n", "n2": "n x 2", "nz": "n x Z", "nz2": "n x Z x 2"}
_NDIM = {"n": 1, "n2": 2, "nz": 2, "nz2": 3}
#: largest accepted |wrap(roller_angles - cfg.roller_angles() - cage_angle)| (rad), plus the float64 rounding of
#: the angles' magnitude (:func:`angle_tolerance`: the angles are not wrapped and grow with the run)
ANGLE_TOL = 1e-9
#: per kind: array field -> (shape code, unit, description)
ARRAYS: dict[str, dict[str, tuple[str, str, str]]] = {
    "state": {
        "ir_pos": ("n2", "m", "measured inner-ring centre (x, y): the probes, noisy"),
        "or_pos": ("n2", "m", "measured outer-ring centre: the probes, noisy"),
        "ir_acc": ("n2", "m/s^2", "measured inner-ring acceleration (net force / mass): the accelerometers, noisy"),
        "or_acc": ("n2", "m/s^2", "measured outer-ring acceleration: the accelerometers, noisy"),
        "f_ext": ("n2", "N", "measured external force on the outer ring: the load cell, noisy"),
        "shaft_speed": ("n", "rad/s", "shaft (inner-ring) speed w_i, counter-clockwise, >= 0, held over the "
                                      "sample period"),
        "cage_angle": ("n", "rad", "cage angle theta_c = integral of cage_ratio w_i dt, 0 at the start of the "
                                   "stream, not wrapped"),
        "roller_angles": ("nz", "rad", "roller angular positions psi_j = psi_j0 + theta_c (psi_j0 = -pi/2 + "
                                       "2 pi j / Z: roller 0 at bottom at t = 0, counter-clockwise), not wrapped"),
    },
    "truth": {
        "roller_loads": ("nz", "N", "simulated contact load Q_j of each roller"),
        "ir_force": ("n2", "N", "simulated net force on the inner ring (m a)"),
        "or_force": ("n2", "N", "simulated net force on the outer ring (m a)"),
        "ir_pos": ("n2", "m", "exact inner-ring centre"),
        "ir_vel": ("n2", "m/s", "exact inner-ring velocity"),
        "or_pos": ("n2", "m", "exact outer-ring centre"),
        "or_vel": ("n2", "m/s", "exact outer-ring velocity"),
    },
    "roller_loads": {
        "roller_loads": ("nz", "N", "estimated contact load Q_j of each roller"),
        "contact_forces": ("nz2", "N", "estimated force of roller j on the outer ring"),
    },
    "ring_forces": {
        "ir_force": ("n2", "N", "estimated net force on the inner ring"),
        "or_force": ("n2", "N", "estimated net force on the outer ring"),
        "ir_pos": ("n2", "m", "estimated inner-ring centre the model was fed (the state estimate)"),
        "or_pos": ("n2", "m", "estimated outer-ring centre the model was fed"),
    },
}

#: per kind: the arrays whose every value must be >= 0 (bad_field otherwise)
NONNEGATIVE: dict[str, tuple[str, ...]] = {"state": ("shaft_speed",)}

#: every reason a message can be rejected for: WireError.reason, and model_error when the estimator fails on a
#: valid block (the keys of the ``rejected`` counts in info stats; twin.service.stream.Rejects takes no other)
#: (bad_angles: roller angles that are not the configuration's angles turned by the cage angle; bad_time: |t0| >
#: MAX_T0, dt not the receiver's sample period, or t0 not following the stream's previous block; too_many_samples:
#: n above the receiving node's block limit; seq_jump: seq more than the tracker's window ahead;
#: internal_error: an unexpected exception in a node's handler, survived; unauthenticated: a receiver holding the
#: run's key got a message without its valid HMAC attachment, see twin.service.auth;
#: a fleet node, twin.service.fleet: unknown_config: a block of a bearing whose simulator has not stated its
#: configuration on twin/info/<id> in time; too_many_bearings: a new bearing id beyond the node's limit)
REASONS = ("oversized", "malformed_json", "non_finite", "unknown_schema", "bad_field", "bad_shape",
           "wrong_rollers", "bad_angles", "wrong_bearing", "duplicate_seq", "out_of_order_seq", "model_error",
           "bad_time", "too_many_samples", "seq_jump", "internal_error", "unauthenticated",
           "unknown_config", "too_many_bearings")


class WireError(TwinError):
    """A message that breaks the wire contract; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str):
        assert reason in REASONS, reason
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


# -- key expressions -------------------------------------------------------------------
def check_bearing_id(bearing_id: str) -> str:
    """``bearing_id`` unchanged if it is one key-expression chunk (1-64 of ``A-Z a-z 0-9 _ . -``), else TwinError."""
    if not isinstance(bearing_id, str) or not _ID_RE.match(bearing_id):
        raise TwinError(f"bearing id must be 1-64 characters of A-Z a-z 0-9 _ . - , got {bearing_id!r}")
    return bearing_id


def key(kind: str, bearing_id: str) -> str:
    """``twin/<kind>/<bearing_id>`` for a data kind or ``info``."""
    if kind not in (*KINDS, *MONITOR_KINDS, "info"):
        raise TwinError(f"unknown message kind {kind!r}")
    return f"twin/{kind}/{check_bearing_id(bearing_id)}"


def data_selector(bearing_id: str) -> str:
    """One subscription for every data kind of a bearing (info is a queryable, not a put)."""
    return f"twin/*/{check_bearing_id(bearing_id)}"


def monitor_kind_of_key(key_expr: str) -> str | None:
    """``health`` or ``alerts`` for a received sample's key ``twin/<kind>/<id>`` of a monitor document, else None."""
    parts = str(key_expr).split("/")
    return parts[1] if len(parts) == 3 and parts[0] == "twin" and parts[1] in MONITOR_KINDS else None


def liveliness_key(node: str, bearing_id: str) -> str:
    """``twin/alive/<bearing_id>/<node>``: the liveliness token a running node holds."""
    if node not in NODES:
        raise TwinError(f"unknown node {node!r}")
    return f"twin/alive/{check_bearing_id(bearing_id)}/{node}"


def kind_of_key(key_expr: str) -> str:
    """The data kind of a received sample's key (``twin/<kind>/<id>``), or raise WireError."""
    parts = str(key_expr).split("/")
    if len(parts) != 3 or parts[0] != "twin" or parts[1] not in KINDS:
        raise WireError("unknown_schema", f"not a twin data key: {key_expr!r}")
    return parts[1]


def schema_id(kind: str) -> str:
    """The schema id of a data kind, ``twin.<kind>.v<VERSION>``."""
    return f"twin.{kind}.v{VERSION}"


_KIND_OF_SCHEMA = {schema_id(k): k for k in KINDS}
_SCHEMA_RE = re.compile(r"^twin\.([a-z_]+)\.v([0-9]+)$")


def _unknown_schema(schema: Any) -> WireError:
    """The unknown_schema error for ``schema``, saying which version this node speaks."""
    m = _SCHEMA_RE.match(schema) if isinstance(schema, str) else None
    if m and int(m.group(2)) != VERSION:
        return WireError("unknown_schema", f"schema {schema!r} is version {m.group(2)} of the wire contract; this "
                                           f"node speaks v{VERSION} only ({', '.join(_KIND_OF_SCHEMA)})")
    return WireError("unknown_schema", f"unknown schema {schema!r}; this node speaks v{VERSION}: "
                                       f"{', '.join(_KIND_OF_SCHEMA)}")


@functools.lru_cache(maxsize=MAX_ROLLERS)
def base_angles(n_rollers: int) -> np.ndarray:
    """psi_j0 (rad, read-only): :meth:`BearingConfig.roller_angles` of a bearing with ``n_rollers`` rollers."""
    a = BearingConfig(n_rollers=n_rollers).roller_angles()
    a.flags.writeable = False
    return a


def angle_tolerance(roller_angles: np.ndarray) -> np.ndarray:
    """Largest accepted residual (rad) of each roller angle: :data:`ANGLE_TOL` plus four float64 roundings of the
    angle's magnitude (angles are not wrapped and grow with the run: 1e7 rad, about a day at 3000 rpm, is
    resolved to 1.9e-9 rad only)."""
    return ANGLE_TOL + 4.0 * np.finfo(np.float64).eps * np.abs(roller_angles)


# -- messages --------------------------------------------------------------------------
@dataclass
class Message:
    """One block of n samples of one kind; ``arrays`` holds the kind's arrays (float64, SI)."""

    kind: str
    bearing_id: str
    seq: int
    t0: float
    dt: float
    arrays: dict[str, np.ndarray]
    model: str | None = None
    sent: float | None = None
    #: the run's stream id (:data:`STREAM_PATTERN`); truth and predictions repeat their state block's
    stream: str = REPLAY_STREAM

    @property
    def n(self) -> int:
        """Samples in the block (rows of the first array; every array has n rows)."""
        return len(next(iter(self.arrays.values())))

    def __getitem__(self, name: str) -> np.ndarray:
        """The array ``name`` (float64, SI units)."""
        return self.arrays[name]

    @property
    def n_rollers(self) -> int | None:
        """Roller count Z of the block's per-roller arrays, or None for a kind without any (ring_forces)."""
        for name, (shape, _, _) in ARRAYS[self.kind].items():
            if shape in ("nz", "nz2"):
                return int(self.arrays[name].shape[1])
        return None

    @property
    def times(self) -> np.ndarray:
        """Sample times t0 + k dt (s)."""
        return self.t0 + self.dt * np.arange(self.n)


def new_stream_id() -> str:
    """A random stream id (64 bits from the OS's CSPRNG, as 16 hex digits): one per simulator run."""
    return secrets.token_hex(8)


def state_message(bearing_id: str, seq: int, cfg: BearingConfig, block: Any, meas: Any = None,
                  sent: float | None = None, stream: str = REPLAY_STREAM) -> Message:
    """The state block of a :class:`twin.physics.simulator.SampleBlock` as measured by ``meas`` (a
    :class:`twin.physics.sensors.Measurements` of the block: positions, accelerations, force; None: exact
    readings) with the block's exact per-sample shaft speed, cage angle and roller angles (computed by the
    simulator for ``cfg``), on stream id ``stream``."""
    if meas is None:
        meas = true_channels(cfg, block.ir_pos, block.or_pos, block.ir_force, block.or_force, block.f_ext)
    arrays = {k: getattr(meas, k) for k in ("ir_pos", "or_pos", "ir_acc", "or_acc", "f_ext")}
    arrays.update({k: getattr(block, k) for k in ("shaft_speed", "cage_angle", "roller_angles")})
    if arrays["roller_angles"].shape[1:] != (cfg.n_rollers,):
        raise TwinError(f"block has {arrays['roller_angles'].shape[1:]} roller angles, the bearing Z = {cfg.n_rollers}")
    return Message("state", bearing_id, seq, float(block.t[0]), cfg.sample_period, arrays, sent=sent, stream=stream)


def truth_message(state: Message, block: Any, sent: float | None = None) -> Message:
    """The ground truth belonging to ``state`` (same stream, seq, t0, n): loads, net forces, exact ring states."""
    arrays = {k: getattr(block, k) for k in ARRAYS["truth"]}
    return Message("truth", state.bearing_id, state.seq, state.t0, state.dt, arrays, sent=sent, stream=state.stream)


def prediction_messages(state: Message, pred: Any, model: str, sent: float | None = None,
                        estimate: Any = None) -> tuple[Message, Message]:
    """roller_loads and ring_forces answering ``state`` from an estimator prediction; ``estimate`` (with
    ``ir_pos``, ``or_pos``) the ring centres the model was fed (None: the state's measured ones)."""
    est = state if estimate is None else estimate
    loads = Message("roller_loads", state.bearing_id, state.seq, state.t0, state.dt,
                    {"roller_loads": pred.roller_loads, "contact_forces": pred.contact_forces}, model=model, sent=sent,
                    stream=state.stream)
    rings = Message("ring_forces", state.bearing_id, state.seq, state.t0, state.dt,
                    {"ir_force": pred.ir_force, "or_force": pred.or_force, "ir_pos": est["ir_pos"] if estimate is None
                     else est.ir_pos, "or_pos": est["or_pos"] if estimate is None else est.or_pos},
                    model=model, sent=sent, stream=state.stream)
    return loads, rings


# -- validation ------------------------------------------------------------------------
def _check_int(name: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or not lo <= v <= hi:
        raise WireError("bad_field", f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
    return int(v)


def _check_float(name: str, v: Any, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.floating):
        raise WireError("bad_field", f"{name} must be a number, got {type(v).__name__}")
    if not math.isfinite(v):
        raise WireError("non_finite", f"{name} is not finite")
    if positive and v <= 0:
        raise WireError("bad_field", f"{name} must be > 0, got {v!r}")
    return float(v)


def _as_array(name: str, value: Any) -> np.ndarray:
    if isinstance(value, np.ndarray):
        a = value
    else:
        try:
            a = np.array(value)
        except (ValueError, TypeError) as exc:  # ragged nesting
            raise WireError("bad_shape", f"{name} is not a rectangular array") from exc
    if a.dtype.kind == "O":
        if any(x is None for x in a.ravel()):
            raise WireError("non_finite", f"{name} contains null (how JSON writers encode NaN or inf)")
        raise WireError("bad_shape", f"{name} is not a rectangular array of numbers")
    if a.dtype.kind not in "iuf":
        raise WireError("bad_field", f"{name} must hold numbers, got {a.dtype} values")
    a = np.ascontiguousarray(a, dtype=np.float64)
    if not np.isfinite(a).all():  # the method: 1.4 us less per array than np.all
        raise WireError("non_finite", f"{name} contains NaN or inf")
    return a


def _check_arrays(kind: str, raw: dict[str, Any], n: int | None, n_rollers: int | None) -> dict[str, np.ndarray]:
    """Convert and check every array of ``kind``: shapes, one n, one Z (= ``n_rollers`` if given)."""
    out = {}
    z = n_rollers
    for name, (shape, _, _) in ARRAYS[kind].items():
        a = _as_array(name, raw[name])
        if a.ndim != _NDIM[shape] or (shape in ("n2", "nz2") and a.shape[-1] != 2):
            raise WireError("bad_shape", f"{name} must be {SHAPE_DOC[shape]}, got shape {a.shape}")
        if n is None:
            n = a.shape[0]
        if a.shape[0] != n:
            raise WireError("bad_shape", f"{name} has {a.shape[0]} rows, expected n = {n}")
        if shape in ("nz", "nz2"):
            got_z = a.shape[1]
            if z is None:
                z = got_z
            if got_z != z:
                raise WireError("wrong_rollers", f"{name} is for Z = {got_z} rollers, expected Z = {z}")
            if not 3 <= got_z <= MAX_ROLLERS:
                raise WireError("bad_shape", f"{name}: roller count must be in [3, {MAX_ROLLERS}], got {got_z}")
        out[name] = a
    if n is None or not 1 <= n <= MAX_BLOCK_SAMPLES:
        raise WireError("bad_shape", f"a block must hold 1 to {MAX_BLOCK_SAMPLES} samples, got {n}")
    return out


def _check_nonnegative(kind: str, arrays: dict[str, np.ndarray]) -> None:
    """bad_field unless every value of the kind's :data:`NONNEGATIVE` arrays is >= 0."""
    for name in NONNEGATIVE.get(kind, ()):
        a = arrays[name]
        if (a < 0).any():
            k = int(np.argmax(a < 0))
            raise WireError("bad_field", f"{name} must be >= 0 ({ARRAYS[kind][name][1]}), got {a[k]!r} at sample {k}")


def _check_rotation(arrays: dict[str, np.ndarray]) -> None:
    """bad_angles unless each roller angle of a state block is psi_j0 + its cage angle (mod 2 pi)."""
    psi, cage = arrays["roller_angles"], arrays["cage_angle"]
    d = psi - base_angles(psi.shape[1]) - cage[:, None]
    d -= 2.0 * np.pi * np.round(d / (2.0 * np.pi))  # wrapped into [-pi, pi]
    bad = np.abs(d) > angle_tolerance(psi)
    if bad.any():
        k, j = (int(i) for i in np.argwhere(bad)[0])
        raise WireError("bad_angles", f"roller_angles[{k}, {j}] = {psi[k, j]!r} rad is not the configuration's "
                                      f"psi_{j} turned by cage_angle[{k}] = {cage[k]!r} rad (off by {d[k, j]:.3g} rad)")


def _check_block_limit(n: int, max_n: int | None) -> None:
    if max_n is not None and n > max_n:
        raise WireError("too_many_samples", f"a block of {n} samples exceeds this node's limit of {max_n}")


def validate(msg: Message, n_rollers: int | None = None, bearing_id: str | None = None,
             n: int | None = None, dt: float | None = None, max_n: int | None = None) -> Message:
    """Check (and normalise to float64 arrays) a message against the contract.

    ``n_rollers``, ``bearing_id`` and ``n``, when given, are what the receiver expects; ``dt``, when given, is the
    receiver's sample period (the block's dt must match it within :data:`DT_RTOL`, else ``bad_time``) and ``max_n``
    its block limit (``too_many_samples`` above it). |t0| above :data:`MAX_T0` and dt outside [:data:`MIN_DT`,
    :data:`MAX_DT`] are always ``bad_time``.
    """
    if msg.kind not in KINDS:
        raise WireError("unknown_schema", f"unknown message kind {msg.kind!r}")
    if not isinstance(msg.bearing_id, str) or not _ID_RE.match(msg.bearing_id):
        raise WireError("bad_field", f"bad bearing_id {msg.bearing_id!r}")
    if bearing_id is not None and msg.bearing_id != bearing_id:
        raise WireError("wrong_bearing", f"message for bearing {msg.bearing_id!r}, expected {bearing_id!r}")
    if not isinstance(msg.stream, str) or not _STREAM_RE.match(msg.stream):
        raise WireError("bad_field", f"stream must be 16 lower-case hex digits, got {msg.stream!r}")
    msg.seq = _check_int("seq", msg.seq, 0, 2**53)
    msg.t0 = _check_float("t0", msg.t0)
    msg.dt = _check_float("dt", msg.dt, positive=True)
    if abs(msg.t0) > MAX_T0:
        raise WireError("bad_time", f"|t0| = {abs(msg.t0):.6g} s exceeds {MAX_T0:g} s")
    if not MIN_DT <= msg.dt <= MAX_DT:
        raise WireError("bad_time", f"dt = {msg.dt!r} s is outside [{MIN_DT:g}, {MAX_DT:g}] s")
    if dt is not None and abs(msg.dt - dt) > DT_RTOL * dt:
        raise WireError("bad_time", f"dt = {msg.dt!r} s is not this node's sample period {dt!r} s")
    if msg.sent is not None:
        msg.sent = _check_float("sent", msg.sent)
    missing = set(ARRAYS[msg.kind]) - set(msg.arrays)
    extra = set(msg.arrays) - set(ARRAYS[msg.kind])
    if missing or extra:
        raise WireError("bad_field", f"{msg.kind}: missing {sorted(missing)}, unexpected {sorted(extra)}")
    if n is not None:
        _check_block_limit(n, max_n)
    msg.arrays = _check_arrays(msg.kind, msg.arrays, n, n_rollers)
    _check_block_limit(len(next(iter(msg.arrays.values()))), max_n)
    _check_nonnegative(msg.kind, msg.arrays)
    if msg.kind == "state":
        _check_rotation(msg.arrays)
    if msg.kind in PREDICTION_KINDS:
        if not isinstance(msg.model, str) or not 1 <= len(msg.model) <= 200:
            raise WireError("bad_field", f"{msg.kind} needs a model id (string of 1-200 characters)")
    elif msg.model is not None:
        raise WireError("bad_field", f"{msg.kind} carries no model field")
    return msg


# -- encode / decode -------------------------------------------------------------------
def encode(msg: Message, binary: bool = False) -> bytes:
    """Validate and serialise to JSON bytes (``binary``: the binary layout of the module docstring); raise
    WireError rather than send a bad message."""
    validate(msg)
    doc: dict[str, Any] = {"schema": schema_id(msg.kind), "bearing_id": msg.bearing_id, "stream": msg.stream,
                           "seq": int(msg.seq),
                           "t0": float(msg.t0), "dt": float(msg.dt), "n": int(msg.n)}
    if msg.sent is not None:
        doc["sent"] = float(msg.sent)
    if msg.model is not None:
        doc["model"] = msg.model
    if binary:
        return _pack_binary(doc, [(k, msg.arrays[k]) for k in ARRAYS[msg.kind]])
    doc.update(msg.arrays)
    data = orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError("oversized", f"{len(data)} bytes > {MAX_PAYLOAD_BYTES}; publish smaller blocks")
    return data


def _pack_binary(header: dict[str, Any], arrays: list[tuple[str, np.ndarray]]) -> bytes:
    """The binary payload of a header and its (validated, float64) arrays."""
    header = {**header, "arrays": [[k, list(a.shape)] for k, a in arrays]}
    head = orjson.dumps(header)
    head += b" " * ((-(len(head) + _BINARY_PREFIX)) % 8)
    data = b"".join([BINARY_MAGIC, struct.pack("<I", len(head)), head,
                     *(np.ascontiguousarray(a, dtype="<f8").tobytes() for _, a in arrays)])
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError("oversized", f"{len(data)} bytes > {MAX_PAYLOAD_BYTES}; publish smaller blocks")
    return data


def is_binary(payload: bytes | bytearray | memoryview | str) -> bool:
    """Whether ``payload`` is in the binary layout (starts with :data:`BINARY_MAGIC`)."""
    return not isinstance(payload, str) and bytes(payload[:len(BINARY_MAGIC)]) == BINARY_MAGIC


def _parse_binary(payload: bytes | bytearray | memoryview) -> dict[str, Any]:
    """The message fields of a binary payload, its arrays as float64 numpy arrays (checked as JSON ones are)."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError("oversized", f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    if len(payload) < _BINARY_PREFIX:
        raise WireError("malformed_json", f"binary payload of {len(payload)} bytes has no header")
    (size,) = struct.unpack_from("<I", payload, len(BINARY_MAGIC))
    start = _BINARY_PREFIX + size
    if start > len(payload):
        raise WireError("malformed_json", f"binary header of {size} bytes runs past the {len(payload)}-byte payload")
    try:
        doc = orjson.loads(bytes(payload[_BINARY_PREFIX:start]))
    except orjson.JSONDecodeError as exc:
        raise WireError("malformed_json", f"binary header: {exc}") from exc
    if not isinstance(doc, dict):
        raise WireError("malformed_json", f"binary header must be a JSON object, got {type(doc).__name__}")
    layout = doc.pop("arrays", None)
    if not isinstance(layout, list):
        raise WireError("bad_field", "binary header lacks its 'arrays' list of [name, shape]")
    shapes: list[tuple[str, tuple[int, ...], int]] = []  # name, shape, values
    seen = set(doc)
    for item in layout:
        ok = (type(item) is list and len(item) == 2 and type(item[0]) is str and type(item[1]) is list
              and 1 <= len(item[1]) <= 3
              and all(type(d) is int and 0 <= d <= MAX_PAYLOAD_BYTES for d in item[1]))  # JSON ints: no bool
        if not ok:
            raise WireError("bad_field", f"binary header: arrays entry {item!r} is not [name, shape of 1-3 sizes]")
        if item[0] in seen:
            raise WireError("bad_field", f"binary header: field {item[0]!r} given twice")
        seen.add(item[0])
        shapes.append((item[0], tuple(item[1]), math.prod(item[1])))
    total = sum(count for _, _, count in shapes)
    if 8 * total != len(payload) - start:
        raise WireError("bad_shape", f"binary payload carries {len(payload) - start} bytes of array data, its "
                                     f"shapes need {8 * total}")
    data = np.frombuffer(payload, dtype="<f8", count=total, offset=start).astype(np.float64)  # one copy, owned
    off = 0
    for name, sh, count in shapes:
        doc[name] = data[off:off + count].reshape(sh)  # disjoint views of the copy
        off += count
    return doc


#: the bytes a JSON array of numbers holds besides its brackets and commas: the numbers' characters and whitespace
_NUMBER_TEXT = b"0123456789.eE+- \t\n\r"
#: bytes of array text read per number to find its brackets and commas: the longest float64 in JSON
#: ("-2.2250738585072014e-308") and a space
_NUMBER_BYTES = 25


@functools.lru_cache(maxsize=64)
def _skeleton(shape: tuple[int, ...]) -> bytes:
    """The brackets and commas of a rectangular JSON array of ``shape``, without numbers or whitespace."""
    if len(shape) == 1:
        return b"[" + b"," * max(shape[0] - 1, 0) + b"]"
    return b"[" + b",".join([_skeleton(shape[1:])] * shape[0]) + b"]"


def _numeric_array(payload: bytes, key: str, value: simdjson.Array) -> np.ndarray | None:
    """``value`` (the top-level ``key`` of ``payload``) as a float64 array, or None unless it is a rectangular
    array of numbers: its flat values come from simdjson, its shape from the first element at each depth, and
    its text, less the numbers, must be exactly the brackets and commas of that shape (so ragged or mixed-depth
    nesting, strings, null and booleans are None)."""
    shape = []
    el: Any = value
    while isinstance(el, simdjson.Array):
        shape.append(len(el))
        if not shape[-1]:
            break
        el = el[0]
    flat = np.frombuffer(value.as_buffer(of_type="d"), dtype=np.float64)
    marker = orjson.dumps(key) + b":"
    at = payload.find(marker)  # the key itself: without backslashes no string holds a quote, and no object nests
    if flat.size != math.prod(shape) or at < 0:
        return None
    start = at + len(marker)
    skeleton = _skeleton(tuple(shape))
    text = payload[start:start + len(skeleton) + _NUMBER_BYTES * flat.size].translate(None, _NUMBER_TEXT)
    if len(text) < len(skeleton):  # more whitespace than a number's worth per number: the whole rest
        text = payload[start:].translate(None, _NUMBER_TEXT)
    if not text.startswith(skeleton):
        return None
    return flat.reshape(shape).copy()


def _parse_numeric(payload: bytes) -> dict[str, Any] | None:
    """The JSON object of ``payload`` with every array already a float64 ndarray, parsed by simdjson (a block's
    arrays several times faster than orjson's lists turned into arrays); None where this path does not decide
    alone (not an object, a backslash anywhere, a duplicate key, a nested object, an array that is not rectangular
    numbers, a number out of range): then :func:`_parse` decides and words the error."""
    if b"\\" in payload:  # an escape: a string might hold a quote and so text that looks like a key
        return None
    try:
        doc = simdjson.Parser().parse(payload)  # a parser per call (0.5 us): no state shared between threads
        if not isinstance(doc, simdjson.Object):
            return None
        keys = list(doc.keys())
        if len(set(keys)) != len(keys):
            return None
        out: dict[str, Any] = {}
        for k in keys:
            v = doc[k]
            if isinstance(v, simdjson.Array):
                v = _numeric_array(payload, k, v)
                if v is None:
                    return None
            elif isinstance(v, simdjson.Object):
                return None
            out[k] = v
        return out
    except (ValueError, TypeError, KeyError, IndexError):  # simdjson's parse, number and type errors
        return None


def _parse(payload: bytes | bytearray | memoryview | str, numeric: bool = False) -> dict[str, Any]:
    """The JSON object of ``payload`` (``numeric``: with its arrays as float64 ndarrays where that is quicker)."""
    if isinstance(payload, str):
        payload = payload.encode()
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError("oversized", f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    if numeric:
        doc = _parse_numeric(bytes(payload))
        if doc is not None:
            return doc
    try:
        doc = orjson.loads(payload)
    except orjson.JSONDecodeError as exc:
        text = bytes(payload)
        if b"NaN" in text or b"Infinity" in text or "infinity" in str(exc):
            raise WireError("non_finite", f"NaN or inf in the payload ({exc})") from exc
        raise WireError("malformed_json", str(exc)) from exc
    if not isinstance(doc, dict):
        raise WireError("malformed_json", f"payload must be a JSON object, got {type(doc).__name__}")
    return doc


def decode(payload: bytes | bytearray | memoryview | str, *, kind: str | None = None,
           n_rollers: int | None = None, bearing_id: str | None = None, dt: float | None = None,
           max_n: int | None = None) -> Message:
    """Parse and validate one data message.

    ``kind`` (from the key expression) must match the schema; ``n_rollers``, ``bearing_id`` and ``dt`` (the sample
    period), when given, must match the receiver's configuration; ``max_n`` is the receiver's block limit
    (see :func:`validate`). JSON and binary payloads (:func:`is_binary`) are both accepted.
    """
    doc = _parse_binary(payload) if is_binary(payload) else _parse(payload, numeric=True)
    schema = doc.get("schema")
    got_kind = _KIND_OF_SCHEMA.get(schema) if isinstance(schema, str) else None
    if got_kind is None:
        raise _unknown_schema(schema)
    if kind is not None and got_kind != kind:
        raise WireError("unknown_schema", f"schema {schema!r} received on a {kind!r} key")
    allowed = {*HEADER, "sent", *ARRAYS[got_kind], *(("model",) if got_kind in PREDICTION_KINDS else ())}
    missing = [k for k in (*HEADER, *ARRAYS[got_kind]) if k not in doc]
    extra = sorted(set(doc) - allowed)
    if missing or extra:
        raise WireError("bad_field", f"{schema}: missing {missing}, unexpected {extra}")
    n = _check_int("n", doc["n"], 1, MAX_BLOCK_SAMPLES)
    msg = Message(got_kind, doc["bearing_id"], doc["seq"], doc["t0"], doc["dt"],
                  {k: doc[k] for k in ARRAYS[got_kind]}, model=doc.get("model"), sent=doc.get("sent"),
                  stream=doc["stream"])
    return validate(msg, n_rollers=n_rollers, bearing_id=bearing_id, n=n, dt=dt, max_n=max_n)


# -- info (queryable replies) ----------------------------------------------------------
def info_payload(node: str, bearing_id: str, cfg: BearingConfig, model: dict[str, Any] | None,
                 stats: dict[str, Any]) -> bytes:
    """Reply to ``twin/info/<id>``: which node answers, the bearing configuration, model card, live stats."""
    if node not in NODES:
        raise TwinError(f"unknown node {node!r}")
    doc = {"schema": f"twin.info.v{VERSION}", "node": node, "bearing_id": check_bearing_id(bearing_id),
           "config": cfg.to_dict(), "model": model, "stats": stats}
    return orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS)


def decode_info(payload: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    """Parse and check one info reply (schema, node, a valid BearingConfig); WireError or TwinError if bad."""
    doc = _parse(payload)
    if doc.get("schema") != f"twin.info.v{VERSION}" or doc.get("node") not in NODES:
        raise WireError("unknown_schema", f"not a twin.info.v{VERSION} reply (this node speaks v{VERSION}): "
                                          f"schema {doc.get('schema')!r}, node {doc.get('node')!r}")
    BearingConfig.from_dict(doc.get("config"))
    return doc


# -- monitor documents: health and alerts ------------------------------------------------------------------------
#: the outcome a finding names (twin.monitor.diagnosis.SIGNATURES' kinds)
FINDING_KINDS = ("outer", "inner", "roller")
#: the detector a health document's findings come from: ``envelope`` (envelope spectrum of the band-passed
#: residual), ``raw`` (the residual's own spectrum, lines folded: streams slower than the band), ``none`` (no
#: analysis: the shaft stands still, or the window is still too short)
DETECTORS = ("envelope", "raw", "none")
#: alert events: s0 below its limit and back, a finding appearing and clearing
ALERT_EVENTS = ("s0_low", "s0_ok", "finding", "finding_cleared")
#: the most values of a health document's spectrum (and its marker lines, notes)
MAX_SPECTRUM = 2048
MAX_LINES = 64
MAX_TEXT = 1000

_NUM = {"type": "number"}
_NONNEG = {"type": "number", "minimum": 0}
_OPT_NONNEG = {"type": ["number", "null"], "minimum": 0}
_COMMON_DOC = {
    "bearing_id": {"type": "string", "pattern": ID_PATTERN},
    "seq": {"type": "integer", "minimum": 0, "maximum": 2**53,
            "description": "document counter of this kind; 0 at the monitor's (or the stream's) start"},
    "sent": {"type": "number", "description": "optional wall-clock publish time, s since the UNIX epoch"},
}
_FINDING = {
    "type": "object", "additionalProperties": False,
    "required": ["kind", "frequency", "expected_frequency", "snr", "harmonic_snr", "severity", "angle"],
    "properties": {
        "kind": {"enum": list(FINDING_KINDS), "description": "outer race, inner race or roller"},
        "frequency": {**_NUM, "description": "measured line (unfolded), Hz"},
        "expected_frequency": {**_NONNEG, "description": "BPFO, BPFI or FTF from the geometry, Hz"},
        "snr": {**_NUM, "description": "line over its local background, dB"},
        "harmonic_snr": {**_NUM, "description": "second harmonic over its background, dB"},
        "severity": {**_NUM, "description": "the residual's pulse height, N"},
        "angle": {"type": ["number", "null"], "description": "outer-race dent centre, rad (else null)"},
    },
}
_BY_FINDING_KIND = {"type": "object", "additionalProperties": False, "required": [],
                    "properties": {k: _NUM for k in FINDING_KINDS}}
#: JSON Schema of ``twin/health/<id>`` (the single definition: the schema file and :func:`check_document` use it)
HEALTH_SCHEMA: dict[str, Any] = {
    "title": "condition of one bearing over the monitor's last window, on twin/health/<bearing_id>",
    "type": "object", "additionalProperties": False,
    "properties": {
        "schema": {"const": f"twin.health.v{VERSION}"},
        **_COMMON_DOC,
        "t0": {**_NUM, "description": "simulated time of the window's first sample, s"},
        "t1": {**_NUM, "description": "simulated time just after the window's last sample, s"},
        "model": {"type": ["string", "null"], "maxLength": 200, "description": "id of the twin's model"},
        "samples": {"type": "integer", "minimum": 1, "maximum": 10_000_000,
                    "description": "samples in the window (state, truth and estimates paired by seq)"},
        "sample_rate": {"type": "number", "exclusiveMinimum": 0, "description": "Hz"},
        "mean_rpm": {**_NONNEG, "description": "mean shaft speed over the window, rpm"},
        "max_contact_pressure": {**_NONNEG, "description": "largest Hertz pressure over the window (twin), Pa"},
        "min_s0": {**_OPT_NONNEG, "description": "smallest static safety factor (4000 MPa / p_max)^2 over the window "
                                                "(null: unloaded)"},
        "s0_limit": {**_NONNEG, "description": "the monitor's s0 alert limit"},
        "radial_load": {**_NONNEG, "description": "mean radial load carried by the rollers over the window, N"},
        "load_zone": {**_OPT_NONNEG, "description": "mean angular extent of the load zone, rad (null: unloaded)"},
        "frequencies": {"type": ["object", "null"], "additionalProperties": False,
                        "required": ["shaft", "ftf", "bpfo", "bpfi", "bsf"],
                        "properties": {k: _NONNEG for k in ("shaft", "ftf", "bpfo", "bpfi", "bsf")},
                        "description": "characteristic frequencies at the mean speed, Hz (null: standing still)"},
        "load_rating": {**_NONNEG, "description": "basic dynamic load rating C, N"},
        "l10": {**_OPT_NONNEG, "description": "basic rating life at the window's mean load, million revolutions "
                                             "(null: unloaded)"},
        "life_consumed": {**_NONNEG, "description": "fraction of L10 used since the stream started (Palmgren-Miner; "
                                                   "0 again when the stream or the monitor restarts)"},
        "stream_time": {**_NONNEG, "description": "simulated time the life was summed over, s"},
        "detector": {"enum": list(DETECTORS), "description": "which spectrum the findings come from"},
        "snr": {**_BY_FINDING_KIND, "description": "each analysed kind's line over its background, dB"},
        "amplitude": {**_BY_FINDING_KIND, "description": "each analysed kind's line amplitude, N"},
        "threshold": {**_OPT_NONNEG, "description": "line amplitude a finding needs (its fraction of the radial "
                                                  "load), N (null: no analysis)"},
        "findings": {"type": "array", "items": _FINDING, "maxItems": len(FINDING_KINDS)},
        "spectrum_df": {**_NONNEG, "description": "frequency step of spectrum, Hz (spectrum[k] is at k df)"},
        "spectrum": {"type": "array", "items": _NONNEG, "maxItems": MAX_SPECTRUM,
                     "description": "line amplitude of the analysed spectrum, N (largest over each df; empty: none)"},
        "spectrum_lines": {"type": "array", "maxItems": MAX_LINES, "description": "where the characteristic lines "
                           "appear in spectrum (folded into 0..fs/2 by a slow stream)",
                           "items": {"type": "object", "additionalProperties": False,
                                     "required": ["label", "frequency"],
                                     "properties": {"label": {"type": "string", "minLength": 1, "maxLength": 40},
                                                    "frequency": {**_NONNEG, "description": "Hz"}}}},
        "notes": {"type": "array", "maxItems": 8, "items": {"type": "string", "maxLength": MAX_TEXT}},
    },
}
HEALTH_SCHEMA["required"] = [k for k in HEALTH_SCHEMA["properties"] if k != "sent"]
#: JSON Schema of ``twin/alerts/<id>``: one edge-triggered event
ALERT_SCHEMA: dict[str, Any] = {
    "title": "an edge-triggered condition event of one bearing, on twin/alerts/<bearing_id>",
    "type": "object", "additionalProperties": False,
    "properties": {
        "schema": {"const": f"twin.alerts.v{VERSION}"},
        **_COMMON_DOC,
        "t": {**_NUM, "description": "simulated time of the health evaluation that saw the change, s"},
        "event": {"enum": list(ALERT_EVENTS), "description": "s0_low / finding: a condition starts; s0_ok / "
                                                             "finding_cleared: it ends"},
        "active": {"type": "boolean", "description": "true while the condition holds after this event"},
        "kind": {"type": ["string", "null"], "enum": [*FINDING_KINDS, None],
                 "description": "the finding's kind (null for s0 events)"},
        "reason": {"type": "string", "minLength": 1, "maxLength": MAX_TEXT, "description": "why, in words"},
        "value": {"type": ["number", "null"], "description": "s0, or the finding's line amplitude (N)"},
        "limit": {"type": ["number", "null"], "description": "the s0 limit, or the amplitude threshold (N)"},
    },
}
ALERT_SCHEMA["required"] = [k for k in ALERT_SCHEMA["properties"] if k != "sent"]
DOCUMENT_SCHEMAS = {"health": HEALTH_SCHEMA, "alerts": ALERT_SCHEMA}


def _type_ok(value: Any, t: str) -> bool:
    if t == "null":
        return value is None
    if t == "boolean":
        return isinstance(value, bool)
    if t == "integer":
        return isinstance(value, int | np.integer) and not isinstance(value, bool)
    if t == "number":
        return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    if t == "string":
        return isinstance(value, str)
    if t == "array":
        return isinstance(value, list | tuple)
    return isinstance(value, dict)  # "object"


def check_document(value: Any, schema: dict[str, Any], path: str = "$") -> None:
    """WireError unless ``value`` matches ``schema`` (the JSON Schema subset of :data:`DOCUMENT_SCHEMAS`: const,
    enum, type, minimum, exclusiveMinimum, maximum, pattern, min/maxLength, min/maxItems, items, properties,
    required, additionalProperties false); numbers must be finite."""
    if "const" in schema and value != schema["const"]:
        raise WireError("unknown_schema", f"{path} must be {schema['const']!r}, got {value!r}")
    if "enum" in schema and not any(value == e and type(value) is type(e) for e in schema["enum"]):
        raise WireError("bad_field", f"{path} must be one of {schema['enum']}, got {value!r}")
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        if not any(_type_ok(value, t) for t in types):
            raise WireError("bad_field", f"{path} must be {' or '.join(types)}, got {type(value).__name__}")
    if _type_ok(value, "number"):
        if not math.isfinite(value):
            raise WireError("non_finite", f"{path} is not finite")
        if "minimum" in schema and value < schema["minimum"] or "maximum" in schema and value > schema["maximum"]:
            raise WireError("bad_field", f"{path} = {value!r} is out of range")
        if "exclusiveMinimum" in schema and value <= schema["exclusiveMinimum"]:
            raise WireError("bad_field", f"{path} must be > {schema['exclusiveMinimum']}, got {value!r}")
    elif isinstance(value, str):
        if not schema.get("minLength", 0) <= len(value) <= schema.get("maxLength", MAX_TEXT):
            raise WireError("bad_field", f"{path}: a string of {len(value)} characters is out of range")
        if "pattern" in schema and not re.match(schema["pattern"], value):
            raise WireError("bad_field", f"{path}: {value!r} does not match {schema['pattern']}")
    elif isinstance(value, list | tuple):
        if not schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", MAX_SPECTRUM):
            raise WireError("bad_shape", f"{path}: {len(value)} items is out of range")
        for i, v in enumerate(value):
            check_document(v, schema.get("items", {}), f"{path}[{i}]")
    elif isinstance(value, dict):
        props = schema.get("properties", {})
        missing = [k for k in schema.get("required", ()) if k not in value]
        extra = sorted(k for k in value if k not in props) if schema.get("additionalProperties") is False else []
        if missing or extra:
            raise WireError("bad_field", f"{path}: missing {missing}, unexpected {extra}")
        for k, v in value.items():
            if k in props:
                check_document(v, props[k], f"{path}.{k}")


def encode_document(kind: str, doc: dict[str, Any]) -> bytes:
    """Validate a health or alerts document (``schema`` set to its id when absent) and serialise it to JSON bytes;
    WireError rather than send a bad one."""
    if kind not in MONITOR_KINDS:
        raise TwinError(f"unknown document kind {kind!r}; one of {', '.join(MONITOR_KINDS)}")
    doc = {"schema": schema_id(kind), **doc}
    check_document(doc, DOCUMENT_SCHEMAS[kind])
    data = orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError("oversized", f"{len(data)} bytes > {MAX_PAYLOAD_BYTES}")
    return data


def decode_document(payload: bytes | bytearray | memoryview | str, *, kind: str | None = None,
                    bearing_id: str | None = None) -> dict[str, Any]:
    """Parse and validate one health or alerts document (``kind`` from the key must match its schema;
    ``bearing_id``, when given, must match)."""
    doc = _parse(payload)
    schema = doc.get("schema")
    got = next((k for k in MONITOR_KINDS if schema == schema_id(k)), None)
    if got is None:
        m = _SCHEMA_RE.match(schema) if isinstance(schema, str) else None
        if m and m.group(1) in MONITOR_KINDS:
            raise WireError("unknown_schema", f"schema {schema!r} is version {m.group(2)} of the wire contract; "
                                              f"this node speaks v{VERSION}")
        raise WireError("unknown_schema", f"not a monitor document: schema {schema!r}")
    if kind is not None and got != kind:
        raise WireError("unknown_schema", f"schema {schema!r} received on a {kind!r} key")
    check_document(doc, DOCUMENT_SCHEMAS[got])
    if bearing_id is not None and doc["bearing_id"] != bearing_id:
        raise WireError("wrong_bearing", f"document for bearing {doc['bearing_id']!r}, expected {bearing_id!r}")
    return doc
