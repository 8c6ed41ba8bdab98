"""The recorder and the monitor yield the CPU to the latency path: ``--nice`` lowers a node's nice value and its
session group's, ``twin up`` gives them :data:`twin.service.defaults.BACKGROUND_NICE`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import monitor_node.__main__ as monitor_main
import viz.__main__ as viz_main
from twin.cli import build_parser
from twin.cli.up import background
from twin.service import defaults, priority


def lowered(nice: int, own_session: bool = True) -> tuple[int, int | None]:
    """(nice value, session group's nice value) of a fresh process after priority.lower(nice), leading a session of
    its own or in this one: the test process itself must keep its priority."""
    code = ("import os; from twin.service import priority; "
            f"n = priority.lower({nice}); print(n, os.getpriority(os.PRIO_PROCESS, 0), priority.autogroup_nice())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         start_new_session=own_session).stdout.split()
    assert out[0] == out[1]
    return int(out[0]), None if out[2] == "None" else int(out[2])


def test_lower_sets_the_nice_value_and_the_session_group():
    nice, group = lowered(7)
    assert nice == 7
    if Path("/proc/self/autogroup").exists():
        assert group == 7  # own session (start_new_session): its group is this process alone


def test_a_process_in_another_session_leaves_its_group_alone():
    """Started from a shell or by twin up (its session): the nice value drops, the session's group (the shell's, the
    other nodes') keeps its own."""
    before = priority.autogroup_nice()
    nice, group = lowered(9, own_session=False)
    assert nice == 9 and group == before == priority.autogroup_nice()


def test_lower_zero_changes_nothing_and_bad_values_are_refused():
    assert lowered(0)[0] == 0
    for bad in (-1, 20):
        with pytest.raises(ValueError, match="outside 0..19"):
            priority.lower(bad, autogroup=Path("/nonexistent"))


def test_without_session_groups_the_nice_value_alone_applies(tmp_path):
    code = ("from pathlib import Path; from twin.service import priority; "
            f"print(priority.lower(3, autogroup=Path({str(tmp_path / 'none')!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["3"] and out.stderr == ""


@pytest.mark.parametrize("main", [viz_main, monitor_main])
def test_nodes_take_nice_and_refuse_bad_values(main, capsys):
    assert main.build_parser().parse_args(["--nice", "12"]).nice == 12
    assert main.build_parser().parse_args([]).nice == 0
    with pytest.raises(SystemExit) as exc:
        main.build_parser().parse_args(["--nice", "25"])
    assert exc.value.code == 2
    assert "25 is outside 0..19" in capsys.readouterr().err


def test_twin_up_lowers_the_recorder_and_the_monitor_only():
    args = build_parser().parse_args(["up"])
    assert args.background_nice == defaults.BACKGROUND_NICE == 19
    assert background(args) == ["--nice", "19"]
    assert background(build_parser().parse_args(["up", "--background-nice", "0"])) == []
