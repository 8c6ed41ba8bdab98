"""CPU priority of a node process: the batch consumers (recorder, monitor) yield to the latency path.

The live twin's latency path is simulator -> router -> inference node -> router -> outside client; the recorder
and the monitor only need their share of the CPU over seconds, not within the 10 ms of a block. On a loaded
machine a node started with ``--nice N`` (what ``twin up`` gives the recorder and the monitor,
:data:`twin.service.defaults.BACKGROUND_NICE`) is scheduled after the latency path whenever both want a core.

Where the kernel groups processes by session (``/proc/sys/kernel/sched_autogroup_enabled``, the default of most
distributions) it first shares the CPU fairly between sessions, and a nice value only orders the processes inside
one. ``twin up`` therefore starts its nodes in its own session (each in a process group of its own, so Ctrl-C
reaches only ``twin up``): one scheduling group, inside which the recorder's and the monitor's nice values work.
A node that leads a session of its own (started with ``setsid``) lowers its session group's value too
(``/proc/self/autogroup``); a node started from a shell leaves the shell's group alone. Raising a priority needs
privileges; lowering it never does.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

log = logging.getLogger("twin.node")

#: the range of Linux nice values a node may lower itself to (0: unchanged, 19: the lowest priority)
NICE_MIN, NICE_MAX = 0, 19
#: the session scheduling group of this process (present where the kernel groups by session)
AUTOGROUP = Path("/proc/self/autogroup")


def lower(nice: int, autogroup: Path = AUTOGROUP) -> int:
    """Lower this process's CPU priority to nice value ``nice`` (call it before the node starts its threads, which
    inherit it), and its session group's where the kernel has one and this process leads the session; returns the
    nice value now in effect."""
    if not NICE_MIN <= nice <= NICE_MAX:
        raise ValueError(f"nice value {nice} is outside {NICE_MIN}..{NICE_MAX}")
    if nice == 0:
        return os.getpriority(os.PRIO_PROCESS, 0)
    current = os.getpriority(os.PRIO_PROCESS, 0)
    if nice > current:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    if os.getsid(0) != os.getpid():
        return os.getpriority(os.PRIO_PROCESS, 0)  # the session group is others' too (twin up's, a shell's)
    try:
        autogroup.write_text(f"{nice}\n")
    except FileNotFoundError:
        pass  # no session groups: the nice value alone decides
    except OSError as exc:
        log.warning("could not lower the session group's priority (%s): the nice value alone applies", exc)
    return os.getpriority(os.PRIO_PROCESS, 0)


def autogroup_nice(autogroup: Path = AUTOGROUP) -> int | None:
    """The nice value of this process's session group (None where the kernel has none)."""
    try:
        return int(autogroup.read_text().split()[-1])
    except (FileNotFoundError, ValueError, IndexError):
        return None
