#!/usr/bin/env python3
"""Validate a dexloop LeRobot export against the LeRobotDataset v3.0 layout and its MCAP source.

Usage: check_lerobot.py pyarrow|lerobot DATASET_DIR EXPECT_JSON

EXPECT_JSON is written by tests/station/lerobot_export.rs from the MCAP files: per episode its frame
count, first and last live-operator action, first and last log time; the cameras and their size.

- `pyarrow`: the files LeRobot 0.4.x reads (meta/info.json, meta/tasks.parquet with its pandas
  index, meta/episodes/chunk-000/file-000.parquet, data/chunk-000/file-000.parquet,
  videos/<key>/chunk-000/file-000.mp4 or image columns, meta/stats.json), their column types,
  shapes and row counts, and the values against the source.
- `lerobot`: `LeRobotDataset(repo_id, root=DATASET_DIR)` loads the folder; lengths, feature shapes,
  the first and last action of each episode, timestamps and decoded camera frames match.

Exits 0 if everything conforms, 1 with one line per problem otherwise, 2 on bad usage.
"""

import json
import sys
from pathlib import Path

PROBLEMS = []


def problem(msg):
    PROBLEMS.append(msg)


def close(a, b, tol=1e-6):
    return len(a) == len(b) and all(abs(float(x) - float(y)) <= tol for x, y in zip(a, b))


def check_pyarrow(root, expect):
    import pyarrow.parquet as pq

    info = json.loads((root / "meta/info.json").read_text())
    for key in ["codebase_version", "fps", "robot_type", "features", "data_path", "video_path",
                "total_episodes", "total_frames", "total_tasks", "splits", "chunks_size"]:
        if key not in info:
            problem(f"info.json: no {key}")
    if info.get("codebase_version") != "v3.0":
        problem(f"info.json: codebase_version {info.get('codebase_version')!r}, expected 'v3.0'")
    episodes = expect["episodes"]
    total = sum(e["length"] for e in episodes)
    if info.get("total_frames") != total or info.get("total_episodes") != len(episodes):
        problem(f"info.json: totals {info.get('total_episodes')}/{info.get('total_frames')}, "
                f"expected {len(episodes)}/{total}")
    if info.get("splits") != {"train": f"0:{len(episodes)}"}:
        problem(f"info.json: splits {info.get('splits')}")
    features = info["features"]
    for key, shape in [("observation.state", [54]), ("action", [54])]:
        f = features.get(key, {})
        if f.get("dtype") != "float32" or f.get("shape") != shape or len(f.get("names") or []) != 54:
            problem(f"info.json: feature {key} is {f}")
    video = expect["storage"] == "video"
    for cam in expect["cameras"]:
        key = f"observation.images.{cam}"
        f = features.get(key, {})
        if f.get("dtype") != ("video" if video else "image"):
            problem(f"info.json: {key} dtype {f.get('dtype')}")
        if f.get("shape") != [expect["height"], expect["width"], 3]:
            problem(f"info.json: {key} shape {f.get('shape')}")
        if video and not (root / f"videos/{key}/chunk-000/file-000.mp4").is_file():
            problem(f"no video for {key}")

    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    if data.num_rows != total:
        problem(f"data: {data.num_rows} rows, expected {total}")
    parquet_features = {k for k, f in features.items() if f["dtype"] != "video"}
    if set(data.column_names) != parquet_features:
        problem(f"data columns {sorted(data.column_names)} != features {sorted(parquet_features)}")
    import pyarrow as pa
    for key in ["observation.state", "action"]:
        t = data.schema.field(key).type
        if not (pa.types.is_fixed_size_list(t) and t.list_size == 54 and t.value_type == pa.float32()):
            problem(f"data: {key} has type {t}")
    cols = {name: data.column(name).to_pylist() for name in
            ["action", "timestamp", "frame_index", "episode_index", "index", "log_time_ns"]}
    if cols["index"] != list(range(total)):
        problem("data: index is not 0..N")
    ep_table = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    if len(ep_table) != len(episodes):
        problem(f"meta/episodes: {len(ep_table)} rows, expected {len(episodes)}")
    fps = info["fps"]
    for i, (row, exp) in enumerate(zip(ep_table, episodes)):
        lo, hi = row["dataset_from_index"], row["dataset_to_index"]
        if row["episode_index"] != i or row["length"] != exp["length"] or hi - lo != exp["length"]:
            problem(f"episode {i}: row {row['episode_index']} length {row['length']} [{lo}, {hi}) "
                    f"expected {exp['length']}")
            continue
        if set(cols["episode_index"][lo:hi]) != {i} or cols["frame_index"][lo:hi] != list(range(hi - lo)):
            problem(f"episode {i}: episode_index/frame_index columns do not match its range")
        if not close(cols["action"][lo], exp["first_action"]) or not close(cols["action"][hi - 1], exp["last_action"]):
            problem(f"episode {i}: first/last action differ from the MCAP operator command")
        if cols["log_time_ns"][lo] != exp["first_log_time_ns"] or cols["log_time_ns"][hi - 1] != exp["last_log_time_ns"]:
            problem(f"episode {i}: log times differ from the MCAP")
        for j in range(lo, hi):
            source_s = (cols["log_time_ns"][j] - exp["first_log_time_ns"]) / 1e9
            if abs(cols["timestamp"][j] - source_s) > 1e-4 or abs(cols["timestamp"][j] - (j - lo) / fps) > 1e-5:
                problem(f"episode {i} frame {j - lo}: timestamp {cols['timestamp'][j]} vs source {source_s}")
                break
        for cam in expect["cameras"] if video else []:
            key = f"observation.images.{cam}"
            if abs(row[f"videos/{key}/from_timestamp"] - lo / fps) > 1e-9:
                problem(f"episode {i}: {key} from_timestamp {row[f'videos/{key}/from_timestamp']}")
    tasks = pq.read_table(root / "meta/tasks.parquet")
    pandas_meta = tasks.schema.pandas_metadata or {}
    if pandas_meta.get("index_columns") != ["task"] or tasks.column("task_index").to_pylist() != list(range(tasks.num_rows)):
        problem(f"meta/tasks.parquet: pandas index {pandas_meta.get('index_columns')}")
    stats = json.loads((root / "meta/stats.json").read_text())
    for key in ["observation.state", "action", "timestamp", "index"] + [f"observation.images.{c}" for c in expect["cameras"]]:
        s = stats.get(key)
        if s is None or not {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"} <= set(s):
            problem(f"stats.json: {key} incomplete: {sorted(s) if s else None}")
    if stats.get("action", {}).get("count") != [total]:
        problem(f"stats.json: action count {stats.get('action', {}).get('count')}")
    for cam in expect["cameras"]:
        if len(stats.get(f"observation.images.{cam}", {}).get("mean", [])) != 3:
            problem(f"stats.json: {cam} image stats are not per channel")


def check_lerobot(root, expect):
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("dexloop/export-check", root=root)
    episodes = expect["episodes"]
    total = sum(e["length"] for e in episodes)
    if len(ds) != total or ds.num_episodes != len(episodes):
        problem(f"LeRobotDataset: {ds.num_episodes} episodes / {len(ds)} frames, expected {len(episodes)}/{total}")
        return
    if ds.fps != expect["fps"]:
        problem(f"LeRobotDataset: fps {ds.fps}")
    start = 0
    for i, exp in enumerate(episodes):
        for j, want in [(start, exp["first_action"]), (start + exp["length"] - 1, exp["last_action"])]:
            item = ds[j]
            if tuple(item["action"].shape) != (54,) or tuple(item["observation.state"].shape) != (54,):
                problem(f"item {j}: shapes {tuple(item['action'].shape)} {tuple(item['observation.state'].shape)}")
            if not close(item["action"].tolist(), want):
                problem(f"episode {i} item {j}: action differs from the MCAP operator command")
            if int(item["episode_index"]) != i:
                problem(f"item {j}: episode_index {int(item['episode_index'])}, expected {i}")
            ts = float(item["timestamp"])
            if abs(ts - (j - start) / ds.fps) > 1e-5:
                problem(f"item {j}: timestamp {ts}")
            for cam in expect["cameras"]:
                img = item[f"observation.images.{cam}"]
                if tuple(img.shape) != (3, expect["height"], expect["width"]) or not torch.isfinite(img).all():
                    problem(f"item {j}: {cam} frame shape {tuple(img.shape)}")
                elif not (0.0 <= float(img.min()) and float(img.max()) <= 1.0 and float(img.std()) > 0.0):
                    problem(f"item {j}: {cam} frame values out of [0, 1] or flat")
            if item["task"] != exp["task"]:
                problem(f"item {j}: task {item['task']!r}, expected {exp['task']!r}")
        start += exp["length"]


def main():
    if len(sys.argv) != 4 or sys.argv[1] not in ("pyarrow", "lerobot"):
        print(__doc__, file=sys.stderr)
        return 2
    root, expect = Path(sys.argv[2]), json.loads(Path(sys.argv[3]).read_text())
    (check_pyarrow if sys.argv[1] == "pyarrow" else check_lerobot)(root, expect)
    for p in PROBLEMS:
        print(p)
    if not PROBLEMS:
        print(f"check_lerobot.py {sys.argv[1]}: {root} conforms "
              f"({len(expect['episodes'])} episodes, {sum(e['length'] for e in expect['episodes'])} frames)")
    return 1 if PROBLEMS else 0


if __name__ == "__main__":
    sys.exit(main())
