#!/usr/bin/env python3
"""Read a dVRK ROS 1 bag into per-topic columns the way a researcher would script it today: Python `rosbags`
(`rosbags.rosbag1.Reader`, `Typestore.deserialize_ros1`), one list per channel, header.stamp as time — the peer of
`scripts/bench/load_python.py` for MCAP.

Usage: python3 scripts/bench/load_bag_python.py FILE.bag
Prints one JSON line: {"messages": N, "seconds": wall, "cpu_seconds": CPU, "columns": C}. Used by
`cargo bench --bench load_bag`.
"""

import json
import sys
import time
from collections import defaultdict

from rosbags.rosbag1 import Reader
from rosbags.typesys import Stores, get_typestore

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from load_python import FLATTEN  # noqa: E402  (the same flattening as the MCAP peer)


def main(path):
    t0 = time.perf_counter()
    c0 = time.process_time()
    ts = get_typestore(Stores.ROS1_NOETIC)
    times = defaultdict(list)
    columns = defaultdict(lambda: defaultdict(list))
    n = 0
    with Reader(path) as reader:
        for conn, _t, raw in reader.messages():
            m = ts.deserialize_ros1(raw, conn.msgtype)
            s = m.header.stamp
            times[conn.topic].append(s.sec * 1_000_000_000 + s.nanosec)
            cols = columns[conn.topic]
            for k, v in FLATTEN[conn.msgtype](m).items():
                cols[k].append(v)
            n += 1
    seconds = time.perf_counter() - t0
    cpu_seconds = time.process_time() - c0
    ncols = sum(len(c) for c in columns.values())
    print(json.dumps({"messages": n, "seconds": seconds, "cpu_seconds": cpu_seconds, "columns": ncols}))


if __name__ == "__main__":
    main(sys.argv[1])
