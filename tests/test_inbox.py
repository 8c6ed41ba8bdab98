"""zenoh_io.Inbox: waits without polling, keeps BLOCK back-pressure (nothing lost), closes while full."""

from __future__ import annotations

import threading
import time

from livehelp import free_port, router, session

from twin.service import zenoh_io


def test_inbox_waits_loses_nothing_behind_a_slow_reader_and_closes_while_full():
    """A 4-sample inbox behind a BLOCK publisher of 60 messages: every message arrives once, in order, while the
    reader is slow; get(timeout) returns None after the timeout; close() returns at once with the queue full."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with router(port), session(ep) as s_pub, session(ep) as s_sub:
        inbox = zenoh_io.Inbox(s_sub, "test/x", capacity=4)
        pub = zenoh_io.reliable_publisher(s_pub, "test/x")
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        t = time.monotonic()
        assert inbox.get(timeout=0.2) is None and 0.15 < time.monotonic() - t < 2.0
        th = threading.Thread(target=lambda: [pub.put(str(k).encode()) for k in range(60)], daemon=True)
        th.start()
        got = []
        while len(got) < 60:
            s = inbox.get(timeout=5.0)
            assert s is not None, f"lost after {len(got)}"
            got.append(int(s.payload.to_bytes()))
            if len(got) % 10 == 0:
                time.sleep(0.05)  # a slow reader: the publisher must wait, not drop
        th.join(timeout=5)
        assert got == list(range(60)) and inbox.get(timeout=0) is None
        for k in range(10):  # fill it past its capacity, then close while Zenoh waits to deliver
            pub.put(str(k).encode())
        time.sleep(0.2)
        t = time.monotonic()
        inbox.close()
        assert time.monotonic() - t < 2.0
        pub.undeclare()
