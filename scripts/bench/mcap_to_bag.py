#!/usr/bin/env python3
"""Write the messages of a ROS 2 MCAP recording (CDR) into a ROS 1 bag, message for message, with Python `rosbags`
(an independent writer): each message is converted by `Typestore.cdr_to_ros1` (a std_msgs/Header gains seq 0), its
receipt time is the MCAP log time, its connection carries the ROS 1 (Noetic) message definition.

Usage: python3 scripts/bench/mcap_to_bag.py IN.mcap OUT.bag [none|bz2|lz4]
Used by `cargo bench --bench load_bag` (docs/benchmarks.md).
"""

import sys

from mcap.reader import make_reader
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore


def main(src, dst, compression="none"):
    ros2 = get_typestore(Stores.ROS2_HUMBLE)
    ros1 = get_typestore(Stores.ROS1_NOETIC)
    w = Writer(dst)
    if compression != "none":
        w.set_compression(Writer.CompressionFormat[compression.upper()])
    w.open()
    conns = {}
    n = 0
    with open(src, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            conn = conns.get(channel.id)
            if conn is None:
                conn = w.add_connection(channel.topic, schema.name, typestore=ros1, callerid="/surgemark_bench")
                conns[channel.id] = conn
            w.write(conn, message.log_time, ros2.cdr_to_ros1(message.data, schema.name))
            n += 1
    w.close()
    print(f"{n} messages")


if __name__ == "__main__":
    main(*sys.argv[1:])
