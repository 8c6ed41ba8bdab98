"""Crash-safe recordings: the recorder writes segments, each a complete .rrd that ``rerun rrd verify`` accepts."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
from test_hostile_streams import CFG, K, N, real_stream
from test_live import rrd_rows

from twin.service import wire
from twin.service.segments import next_free_segment, segment_path
from viz.recorder import Recorder

RERUN = Path(os.environ.get("VIRTUAL_ENV", Path(__file__).resolve().parents[1] / ".venv")) / "bin" / "rerun"


def rrd_verify(*paths: str | Path) -> subprocess.CompletedProcess[str]:
    """``rerun rrd verify`` (footers checked) on the files, analytics off."""
    return subprocess.run([str(RERUN), "rrd", "verify", *map(str, paths)], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "RERUN_ANALYTICS": "0"})


def test_segments_are_complete_recordings_that_together_hold_every_sample(tmp_path):
    seg = 0.05  # s of stream: K blocks of N samples at 1 kHz start at 0, 0.02, ... 0.14 s: three segments
    rec = Recorder(CFG, "b0", tmp_path / "r.rrd", segment_s=seg)
    for payloads in real_stream():
        for kind, p in zip(wire.KINDS, payloads, strict=True):
            rec.add(wire.decode(p, kind=kind))
    assert len(rec.segments) == 3 and rec.segments[0] == str(tmp_path / "r.rrd")
    closed = rec.segments[:-1]
    assert all(Path(p).is_file() for p in closed)
    ok = rrd_verify(*closed)  # closed while the recorder still runs: complete files with their footers
    assert ok.returncode == 0, ok.stderr
    rec.close()
    assert rrd_verify(*rec.segments).returncode == 0
    assert segment_path(tmp_path / "r.rrd", 2) == tmp_path / "r-002.rrd" and rec.stats()["segments"] == rec.segments
    t = np.sort(np.concatenate([rrd_rows(p, "rollers/r08/truth") for p in rec.segments]))
    np.testing.assert_allclose(t, np.arange(K * N) * CFG.sample_period, atol=1e-9)
    for p in rec.segments:  # every segment opens on its own: static parts and the blueprint in each
        assert len(rrd_rows(p, "state/f_ext")) > 0
    # a restarted recorder goes on after the segments written before, overwriting none
    again = Recorder(CFG, "b0", tmp_path / "r.rrd", segment_s=seg, first_segment=3)
    again.close()
    assert again.segments == [str(tmp_path / "r-003.rrd")] and next_free_segment(tmp_path / "r.rrd") == 4


def test_a_file_cut_short_fails_verification(tmp_path):
    """What SIGKILL left before segments: a file without its footer, which rrd verify rejects (the control)."""
    rec = Recorder(CFG, "b0", tmp_path / "whole.rrd")
    for payloads in real_stream(2):
        rec.add(wire.decode(payloads[0], kind="state"))
    rec.close()
    data = (tmp_path / "whole.rrd").read_bytes()
    (tmp_path / "cut.rrd").write_bytes(data[: len(data) // 2])
    assert rrd_verify(tmp_path / "whole.rrd").returncode == 0
    assert rrd_verify(tmp_path / "cut.rrd").returncode != 0


def test_segment_files_lists_this_runs_files_in_order(tmp_path):
    """What twin up's summary lists besides the recorders' reports: the files on disk, in segment order, without an
    earlier run's leftovers."""
    import os
    import time

    from twin.service.segments import segment_files

    rec = tmp_path / "twin.rrd"
    for k in (0, 2, 11, 1):
        segment_path(rec, k).write_bytes(b"x")
    (tmp_path / "twin-old.rrd").write_bytes(b"x")  # not a segment name
    assert segment_files(rec) == [segment_path(rec, k) for k in (0, 1, 2, 11)]
    old = time.time() - 3600
    os.utime(segment_path(rec, 11), (old, old))  # an earlier, longer run's
    assert segment_files(rec, since=time.time() - 60) == [segment_path(rec, k) for k in (0, 1, 2)]
