#!/usr/bin/env python3
"""Write the real JIGSAWS trials of a local copy as dVRK-style recordings, to test surgemark's own-recordings path.

    pip install -r scripts/requirements.txt          # rosbags, numpy
    python3 scripts/realdata/jigsaws_to_dvrk.py ../realdata/jigsaws/Suturing OUT --format bag|mcap [--minimal]

The copy is built by ../shared/realdata/build_jigsaws.py outside the checkout; what this writes is just as
unredistributable (JIGSAWS, Gao et al., M2CAI 2014) and goes outside the checkout too: never commit it.

For every trial with kinematics and a transcription, OUT gets:
- `<Trial>.bag` (ROS 1, rosbags' rosbag1 writer, lz4 chunks) or `<Trial>.mcap` (ROS 2 CDR, rosbags' rosbag2 writer
  with the MCAP storage plugin), with the dVRK CRTK topics at the kinematics' 30 Hz: `/PSM1/measured_cp`
  (geometry_msgs/PoseStamped: tool-tip position, orientation from the 3×3 rotation), `/PSM1/measured_cv`
  (geometry_msgs/TwistStamped: linear and angular velocity), `/PSM1/jaw/measured_js` (sensor_msgs/JointState
  `jaw`), the same for PSM2, and `/MTML/...`, `/MTMR/...` with `gripper` for the masters. `--minimal` writes the
  PSM poses and jaws only (no velocities, no masters).
- `<Trial>.jigsaws.annotation.json`: the transcription as surgemark's annotation (track `surgemes`), frame k of the
  kinematics at T0 + round(k · 10⁹ / 30) ns, a line `s e G` the segment [(s − 1)/30, e/30) s after T0 — the rule
  `surgemark import jigsaws` uses.
- `meta.csv`: session, task, surgeon, skill, grs from the meta file (for `surgemark dataset init OUT --meta`).

Patient-side arms: columns 39–57 are PSM1 and 58–76 PSM2, what `import jigsaws --sides auto` decides for the
release (its import report prints the evidence); `--swap` writes them the other way round.
"""

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

T0 = 1_700_000_000 * 10**9
RATE = 30.0
BLOCK = 19
SKILL = {"N": "novice", "I": "intermediate", "E": "expert"}


def frame_ns(k):
    return T0 + int(round(k * 1e9 / RATE))


def quaternion(r):
    """(x, y, z, w) of a row-major 3×3 rotation (Shepperd's method), normalised."""
    m = np.asarray(r, dtype=float).reshape(3, 3)
    t = np.trace(m)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    n = np.linalg.norm(q)
    return q / n if n > 0 else np.array([0.0, 0.0, 0.0, 1.0])


def read_transcription(path):
    out = []
    for line in path.read_text().splitlines():
        p = line.split()
        if len(p) >= 3:
            out.append((int(p[0]), int(p[1]), p[2]))
    return out


def annotation(trial, segments):
    segs = [
        {"start_ns": T0 + int(round((s - 1) * 1e9 / RATE)), "end_ns": T0 + int(round(e * 1e9 / RATE)), "label": g}
        for s, e, g in segments
    ]
    return {
        "format": "surgemark-annotation",
        "version": 1,
        "session_id": trial,
        "session_hash": "",
        "annotator": "jigsaws",
        "tracks": [{"name": "surgemes", "kind": "surgeme", "vocabulary": "jigsaws", "read_only": False,
                    "segments": segs}],
    }


class Types:
    def __init__(self, ros1):
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        t = self.ts.types
        self.Header, self.Time = t["std_msgs/msg/Header"], t["builtin_interfaces/msg/Time"]
        self.Pose, self.Point, self.Quat = t["geometry_msgs/msg/Pose"], t["geometry_msgs/msg/Point"], t[
            "geometry_msgs/msg/Quaternion"]
        self.PoseStamped = t["geometry_msgs/msg/PoseStamped"]
        self.Twist, self.Vector3 = t["geometry_msgs/msg/Twist"], t["geometry_msgs/msg/Vector3"]
        self.TwistStamped = t["geometry_msgs/msg/TwistStamped"]
        self.JointState = t["sensor_msgs/msg/JointState"]

    def header(self, k, ns, frame):
        stamp = self.Time(sec=ns // 10**9, nanosec=ns % 10**9)
        if self.ros1:
            return self.Header(seq=k, stamp=stamp, frame_id=frame)
        return self.Header(stamp=stamp, frame_id=frame)

    def serialize(self, msg, typename):
        if self.ros1:
            return self.ts.serialize_ros1(msg, typename)
        return self.ts.serialize_cdr(msg, typename)


def messages(rows, types, minimal, swap):
    """(topic, type name, ns, message) of one trial, time ordered."""
    psm1, psm2 = (3, 2) if swap else (2, 3)
    arms = [("PSM1", psm1, "jaw"), ("PSM2", psm2, "jaw")]
    if not minimal:
        arms += [("MTML", 0, "gripper"), ("MTMR", 1, "gripper")]
    out = []
    for k, r in enumerate(rows):
        ns = frame_ns(k)
        for arm, b, jaw in arms:
            c = r[b * BLOCK:(b + 1) * BLOCK]
            q = quaternion(c[3:12])
            pose = types.PoseStamped(
                header=types.header(k, ns, arm),
                pose=types.Pose(position=types.Point(x=c[0], y=c[1], z=c[2]),
                                orientation=types.Quat(x=q[0], y=q[1], z=q[2], w=q[3])))
            out.append((f"/{arm}/measured_cp", "geometry_msgs/msg/PoseStamped", ns, pose))
            if not minimal:
                tw = types.TwistStamped(
                    header=types.header(k, ns, arm),
                    twist=types.Twist(linear=types.Vector3(x=c[12], y=c[13], z=c[14]),
                                      angular=types.Vector3(x=c[15], y=c[16], z=c[17])))
                out.append((f"/{arm}/measured_cv", "geometry_msgs/msg/TwistStamped", ns, tw))
            js = types.JointState(header=types.header(k, ns, arm), name=[jaw],
                                  position=np.array([c[18]]), velocity=np.array([], dtype=float),
                                  effort=np.array([], dtype=float))
            out.append((f"/{arm}/jaw/measured_js", "sensor_msgs/msg/JointState", ns, js))
    return out


def write_bag(path, msgs, types):
    from rosbags.rosbag1 import Writer

    path.unlink(missing_ok=True)
    w = Writer(path)
    w.set_compression(Writer.CompressionFormat.LZ4)
    with w:
        conns = {}
        for topic, typ, ns, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=types.ts)
            w.write(conns[topic], ns, types.serialize(msg, typ))


def write_mcap(path, msgs, types):
    from rosbags.rosbag2 import StoragePlugin, Writer

    tmp = path.with_suffix(".rosbag2")
    shutil.rmtree(tmp, ignore_errors=True)
    with Writer(tmp, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for topic, typ, ns, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=types.ts)
            w.write(conns[topic], ns, types.serialize(msg, typ))
    written = list(tmp.glob("*.mcap"))
    assert len(written) == 1, written
    path.unlink(missing_ok=True)
    written[0].rename(path)
    shutil.rmtree(tmp)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("task_dir", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--format", choices=["bag", "mcap"], required=True)
    ap.add_argument("--minimal", action="store_true", help="PSM poses and jaws only")
    ap.add_argument("--swap", action="store_true", help="columns 58-76 as PSM1")
    a = ap.parse_args()
    task = a.task_dir.name
    kin_dir = a.task_dir / "kinematics" / "AllGestures"
    a.out.mkdir(parents=True, exist_ok=True)
    types = Types(a.format == "bag")
    meta = {}
    for line in (a.task_dir / f"meta_file_{task}.txt").read_text().splitlines():
        p = line.split()
        if len(p) >= 3:
            meta[p[0]] = (SKILL.get(p[1], ""), p[2])
    rows_csv = []
    n = 0
    for tr in sorted((a.task_dir / "transcriptions").glob("*.txt")):
        trial = tr.stem
        kin = kin_dir / f"{trial}.txt"
        if not kin.exists() or kin.stat().st_size == 0:
            continue
        rows = np.loadtxt(kin, ndmin=2)
        if rows.shape[1] < 4 * BLOCK:
            continue
        msgs = messages(rows, types, a.minimal, a.swap)
        ext = "bag" if a.format == "bag" else "mcap"
        (write_bag if a.format == "bag" else write_mcap)(a.out / f"{trial}.{ext}", msgs, types)
        (a.out / f"{trial}.jigsaws.annotation.json").write_text(
            json.dumps(annotation(trial, read_transcription(tr)), indent=1))
        skill, grs = meta.get(trial, ("", ""))
        surgeon = trial.rsplit("_", 1)[1][0]
        rows_csv.append(f"{trial},{task.lower()},{surgeon},{skill},{grs}")
        n += 1
    (a.out / "meta.csv").write_text("session,task,surgeon,skill,grs\n" + "\n".join(rows_csv) + "\n")
    print(f"{n} trials of {task} written to {a.out} as {a.format}{' (minimal topics)' if a.minimal else ''}")


if __name__ == "__main__":
    main()
