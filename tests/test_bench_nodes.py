"""benchmarks/bench_nodes.py, small: every node's handler takes the stream it would get live and pairs every block."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_each_node_takes_the_default_stream():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_nodes.py"), "--blocks", "70",
                          "--payload", "binary"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr  # the script asserts that the recorder and the monitor paired all 70
    rows = dict(re.findall(r"^(sim|infer|viz|monitor) +([0-9.]+) ", out.stdout, re.M))
    assert set(rows) == {"sim", "infer", "viz", "monitor"} and all(float(v) > 0 for v in rows.values()), out.stdout
    assert "binary predictions" in out.stdout and "20 blocks timed after 50" in out.stdout
