#!/usr/bin/env python3
"""Seed inputs for the fuzz targets (docs/fuzzing.md), from files in the repository.

Writes fuzz/seeds/<target>/ (not committed: the minimised corpora in fuzz/corpus/ are). Sources: the MCAP
fixtures written by independent writers (tests/fixtures/mcap: Python mcap / rosbags; tests/fixtures/rosbag2: the
ros2/rosbag2 test bags) and the project's own fixtures for the text formats. Schemas
and messages are taken out of the MCAP files with the Python `mcap` reader (`pip install mcap`).

    python3 fuzz/make_seeds.py            # from the repository root
"""
import hashlib
import json
import pathlib
import sys

from mcap.reader import make_reader

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "fuzz" / "seeds"

# Selector bytes of `surgemark::fuzzing::cdr_decode` for the schemas it carries.
CDR_SELECTOR = {
    "geometry_msgs/msg/PoseStamped": 0,
    "geometry_msgs/msg/TransformStamped": 1,
    "geometry_msgs/msg/TwistStamped": 2,
    "geometry_msgs/msg/WrenchStamped": 3,
    "sensor_msgs/msg/JointState": 4,
}


def put(target, name, data):
    d = OUT / target
    d.mkdir(parents=True, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    (d / name).write_bytes(data)


def mcap_files():
    files = sorted((ROOT / "tests" / "fixtures" / "mcap").glob("*.mcap"))
    files += sorted((ROOT / "tests" / "fixtures" / "rosbag2").rglob("*.mcap"))
    return files


def from_mcap(path):
    tag = hashlib.sha1(str(path.relative_to(ROOT)).encode()).hexdigest()[:10]
    put("mcap_read", f"{tag}.mcap", path.read_bytes())
    per_channel = {}
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages():
                n = per_channel.get(channel.id, 0)
                if n >= 3:
                    continue
                per_channel[channel.id] = n + 1
                if schema is None:
                    continue
                if schema.encoding == "ros2msg":
                    if n == 0:
                        put("ros2msg_schema", f"{tag}_{channel.id}.txt", schema.name + "\n" + schema.data.decode(errors="replace"))
                    sel = CDR_SELECTOR.get(schema.name)
                    if sel is not None:
                        put("cdr_decode", f"{tag}_{channel.id}_{n}.bin", bytes([sel]) + message.data)
                    else:
                        head = (schema.name + "\n" + schema.data.decode(errors="replace")).encode() + b"\0"
                        put("cdr_decode", f"{tag}_{channel.id}_{n}.bin", bytes([7]) + head + message.data)
                elif channel.message_encoding == "json":
                    if n == 0 and schema.encoding == "jsonschema":
                        put("json_decode", f"{tag}_{channel.id}_schema.json", b"\0" + schema.data)
                    put("json_decode", f"{tag}_{channel.id}_{n}.json", b"\1" + message.data)
    except Exception as e:  # broken fixtures are seeds for mcap_read only
        print(f"{path}: {e}", file=sys.stderr)


def texts(target, pattern, limit_bytes=200_000):
    for p in sorted(ROOT.glob(pattern)):
        if p.is_file():
            data = p.read_bytes()[:limit_bytes]
            put(target, hashlib.sha1(str(p).encode()).hexdigest()[:10] + p.suffix, data)


def journal_line(seq, base, op):
    body = json.dumps(dict(seq=seq, base=base, **op), separators=(",", ":"))
    return hashlib.sha256(body.encode()).hexdigest()[:16] + " " + body + "\n"


def journals():
    ins = lambda a, b, g: {"kind": "edit", "edit": {"op": "insert", "track": "surgemes",
                                                    "segment": {"start_ns": a, "end_ns": b, "label": g}}}
    lines = [
        journal_line(1, 0, ins(0, 1_000_000_000, "G1")),
        journal_line(2, 0, ins(1_000_000_000, 3_000_000_000, "G2")),
        journal_line(3, 0, {"kind": "edit", "edit": {"op": "split", "track": "surgemes", "at_ns": 2_000_000_000}}),
        journal_line(4, 0, {"kind": "edit", "edit": {"op": "move_boundary", "track": "surgemes",
                                                      "at_ns": 1_000_000_000, "to_ns": 1_500_000_000}}),
        journal_line(5, 0, {"kind": "undo"}),
        journal_line(6, 0, {"kind": "redo"}),
        journal_line(7, 0, {"kind": "edit", "edit": {"op": "merge", "track": "surgemes", "index": 0, "with": "next"}}),
        journal_line(8, 0, {"kind": "edit", "edit": {"op": "relabel", "track": "surgemes", "index": 0, "label": "G3"}}),
        journal_line(9, 0, {"kind": "edit", "edit": {"op": "delete", "track": "surgemes", "index": 0}}),
    ]
    put("journal_replay", "edits.journal", "".join(lines))
    put("journal_replay", "torn.journal", "".join(lines[:3]) + lines[3][:20])
    put("journal_replay", "one.journal", lines[0])


def main():
    for p in mcap_files():
        from_mcap(p)
    for p in sorted((ROOT / "tests" / "fixtures" / "rosbag").glob("*.bag")):
        put("bag_read", p.name, p.read_bytes())
    texts("jigsaws_kinematics", "tests/fixtures/jigsaws/*/kinematics/AllGestures/*.txt", 8192)
    texts("jigsaws_transcription", "tests/fixtures/jigsaws/*/transcriptions/*.txt")
    texts("jigsaws_meta", "tests/fixtures/jigsaws/*/meta_file_*.txt")
    texts("annotation_json", "tests/fixtures/annotations/**/*.json")
    texts("annotation_json", "sample_sessions/**/*.annotation.json")
    texts("keymap_toml", "keymaps/*.toml")
    texts("keymap_toml", "tests/fixtures/keymaps/*.toml")
    texts("eaf_import", "tests/fixtures/eaf/*.eaf")
    texts("labelstudio_import", "tests/fixtures/labelstudio/*.json")
    journals()
    for d in sorted(OUT.iterdir()):
        print(f"{d.name}: {len(list(d.iterdir()))} seeds")


if __name__ == "__main__":
    main()
