#!/usr/bin/env python3
"""Validate dexloop recordings with the official `mcap` Python reader (pip install mcap).

Usage: check_mcap.py DIR

Every *.mcap under DIR is read twice with CRC validation: once with the seeking reader
(`make_reader`, summary, statistics, metadata index) and once linearly with the non-seeking
reader (which also checks the data-section CRC). Every message must be JSON on a `jsonschema`
channel; camera images must be base64 JPEG. Every session.json found under DIR is checked against
its files: each kept episode's per-frame topics must hold exactly `frames` messages.

Exits 0 if everything conforms, 1 with one line per problem otherwise, 2 on bad usage.
"""

import base64
import json
import sys
from collections import Counter
from pathlib import Path

try:
    from mcap.reader import NonSeekingReader, make_reader
except ImportError:  # pragma: no cover - environment problem, not a conformance failure
    print("check_mcap.py: the `mcap` package is missing: pip install mcap", file=sys.stderr)
    sys.exit(2)

PER_FRAME_TOPICS = ["/robot/measured", "/robot/command", "/operator/command", "/control/mode"]
# Written with each frame by the station (synthetic test files may lack it).
LATENCY_TOPIC = "/control/latency"
EPISODE_KEYS = [
    "session", "episode", "task", "prompt", "kind", "dagger_round", "rig", "calibration_id",
    "policy_id", "codec_id", "software_version", "start_time_ns",
]
KINDS = {"demonstration", "policy", "correction", "rl"}


def check_file(path: Path, problems: list) -> Counter:
    """Validate one file; return its per-topic message counts."""
    counts: Counter = Counter()

    def bad(what: str) -> None:
        problems.append(f"{path}: {what}")

    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                bad("no summary section with statistics")
                return counts
            for schema, channel, message in reader.iter_messages():
                counts[channel.topic] += 1
                if schema is None or schema.encoding != "jsonschema":
                    bad(f"{channel.topic}: schema encoding is not jsonschema")
                if channel.message_encoding != "json":
                    bad(f"{channel.topic}: message encoding {channel.message_encoding!r} is not json")
                try:
                    body = json.loads(message.data)
                except ValueError as e:
                    bad(f"{channel.topic} seq {message.sequence}: not JSON: {e}")
                    continue
                if channel.topic.startswith("/camera/"):
                    if schema is None or schema.name != "foxglove.CompressedImage":
                        bad(f"{channel.topic}: schema is not foxglove.CompressedImage")
                    jpeg = base64.b64decode(body.get("data", ""), validate=True)
                    if body.get("format") != "jpeg" or jpeg[:2] != b"\xff\xd8":
                        bad(f"{channel.topic} seq {message.sequence}: data is not a JPEG")
                    stamp = body["timestamp"]
                    if stamp["sec"] * 1_000_000_000 + stamp["nsec"] != message.log_time:
                        bad(f"{channel.topic} seq {message.sequence}: log_time is not the capture time")
            stats = summary.statistics
            by_id = {cid: ch.topic for cid, ch in summary.channels.items()}
            stat_counts = Counter({by_id.get(cid, f"#{cid}"): n for cid, n in stats.channel_message_counts.items()})
            if stat_counts != counts:
                bad(f"statistics counts {dict(stat_counts)} differ from messages read {dict(counts)}")
            if stats.message_count != sum(counts.values()):
                bad(f"statistics message_count {stats.message_count} != {sum(counts.values())}")
            metadata = {m.name: m.metadata for m in reader.iter_metadata()}
            episode = metadata.get("dexloop.episode")
            if episode is None:
                bad("no dexloop.episode metadata record")
            else:
                missing = [k for k in EPISODE_KEYS if k not in episode]
                if missing:
                    bad(f"dexloop.episode lacks {missing}")
                elif episode["kind"] not in KINDS:
                    bad(f"dexloop.episode kind {episode['kind']!r} unknown")
            end = metadata.get("dexloop.episode_end")
            frames = [counts.get(t, 0) for t in PER_FRAME_TOPICS]
            if len(set(frames)) != 1:
                bad(f"per-frame topics disagree: {dict(zip(PER_FRAME_TOPICS, frames))}")
            if LATENCY_TOPIC in counts and counts[LATENCY_TOPIC] != frames[0]:
                bad(f"{LATENCY_TOPIC} has {counts[LATENCY_TOPIC]} messages for {frames[0]} frames")
            if end is not None and int(end["frames"]) != frames[0]:
                bad(f"dexloop.episode_end says {end['frames']} frames, file has {frames[0]}")
            if not header.library:
                bad("header has no library string")
        with open(path, "rb") as f:
            linear = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages())
            if linear != sum(counts.values()):
                bad(f"linear read found {linear} messages, indexed read {sum(counts.values())}")
    except Exception as e:  # the reader's own errors are what we are testing for
        bad(f"official reader failed: {type(e).__name__}: {e}")
    return counts


def check_session(index_path: Path, counts_by_file: dict, problems: list) -> None:
    try:
        index = json.loads(index_path.read_text())
    except ValueError as e:
        problems.append(f"{index_path}: not JSON: {e}")
        return
    seen = set()
    for entry in index.get("episodes", []):
        number = entry["index"]
        if number in seen:
            problems.append(f"{index_path}: episode {number} listed twice")
        seen.add(number)
        path = index_path.parent / entry["file"]
        if entry["outcome"] == "discarded":
            if path.exists():
                problems.append(f"{path}: discarded episode still has a file")
            continue
        if entry["state"] not in ("complete", "recovered"):
            continue
        counts = counts_by_file.get(path.resolve())
        if counts is None:
            problems.append(f"{index_path}: episode {number} file {path} is missing")
            continue
        for topic in PER_FRAME_TOPICS:
            if counts.get(topic, 0) != entry["frames"]:
                problems.append(
                    f"{path}: {topic} has {counts.get(topic, 0)} messages, index says {entry['frames']} frames"
                )


def main(argv: list) -> int:
    if len(argv) != 2 or not Path(argv[1]).is_dir():
        print(__doc__, file=sys.stderr)
        return 2
    root = Path(argv[1])
    problems: list = []
    files = sorted(root.rglob("*.mcap"))
    counts_by_file = {p.resolve(): check_file(p, problems) for p in files}
    indexes = sorted(root.rglob("session.json"))
    for index_path in indexes:
        check_session(index_path, counts_by_file, problems)
    if not files:
        problems.append(f"{root}: no .mcap files found")
    if problems:
        for p in problems:
            print(f"FAIL {p}")
        print(f"check_mcap: {len(problems)} problem(s) in {len(files)} file(s)")
        return 1
    print(f"check_mcap: {len(files)} file(s), {len(indexes)} session index(es) conform")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
