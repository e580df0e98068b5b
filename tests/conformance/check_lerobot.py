#!/usr/bin/env python3
"""Validate a dexloop LeRobot export (v2.1 or v3.0) against its layout and its MCAP source.

Usage: check_lerobot.py pyarrow|lerobot|openpi DATASET_DIR EXPECT_JSON

EXPECT_JSON is written by tests/station/lerobot_export.rs from the MCAP files: the format, per
episode its frame count, first and last live-operator action, first and last log time, task, and
the camera JPEGs the station had at its first and last frame; the cameras and their size.

- `pyarrow`: the files LeRobot reads, by layout. v3.0 (lerobot 0.4.x): meta/info.json,
  meta/tasks.parquet with its pandas index, meta/episodes/chunk-000/file-000.parquet,
  data/chunk-000/file-000.parquet, videos/<key>/chunk-000/file-000.mp4 or image columns,
  meta/stats.json. v2.1 (lerobot 0.3.x, openpi): meta/info.json, meta/episodes.jsonl,
  meta/tasks.jsonl, meta/episodes_stats.jsonl, data/chunk-XXX/episode_XXXXXX.parquet (with their
  Hugging Face schema), videos/chunk-XXX/<key>/episode_XXXXXX.mp4. Column types, shapes, row
  counts, and the values against the source.
- `lerobot`: `LeRobotDataset(repo_id, root=DATASET_DIR)` loads the folder; lengths, feature shapes,
  the first and last action of each episode, timestamps, tasks, and the decoded camera frames
  against the recorded JPEGs match.
- `openpi` (v2.1): what openpi's `create_torch_dataset` does with a LeRobot dataset
  (src/openpi/training/data_loader.py): `LeRobotDatasetMetadata(repo_id)` and `LeRobotDataset(repo_id,
  delta_timestamps={"action": [t / fps for t in range(H)]})` from `$HF_LEROBOT_HOME/<repo_id>`
  (the folder is linked there), the task as the prompt, then the repack of docs/openpi.md.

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
    if expect["format"] == "v2.1":
        return check_pyarrow_v21(root, expect)
    return check_pyarrow_v30(root, expect)


def check_info(info, expect, version, keys):
    for key in ["codebase_version", "fps", "robot_type", "features", "data_path", "video_path",
                "total_episodes", "total_frames", "total_tasks", "splits", "chunks_size"] + keys:
        if key not in info:
            problem(f"info.json: no {key}")
    if info.get("codebase_version") != version:
        problem(f"info.json: codebase_version {info.get('codebase_version')!r}, expected {version!r}")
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
    for cam in expect["cameras"]:
        key = f"observation.images.{cam}"
        f = features.get(key, {})
        if f.get("dtype") != ("video" if expect["storage"] == "video" else "image"):
            problem(f"info.json: {key} dtype {f.get('dtype')}")
        if f.get("shape") != [expect["height"], expect["width"], 3]:
            problem(f"info.json: {key} shape {f.get('shape')}")
    for key in ["station_ids", "rig_sha256s", "codec_ids", "policy_ids", "dexloop_versions"]:
        if not info.get("dexloop", {}).get("distinct", {}).get(key):
            problem(f"info.json: no dexloop provenance {key}")
    return features, total


def check_rows(cols, episodes, ranges, fps):
    """The data columns against the source, episode by episode (`ranges`: [from, to) rows)."""
    for i, ((lo, hi), exp) in enumerate(zip(ranges, episodes)):
        if hi - lo != exp["length"]:
            problem(f"episode {i}: {hi - lo} rows, expected {exp['length']}")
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


def check_pyarrow_v21(root, expect):
    import pyarrow as pa
    import pyarrow.parquet as pq

    info = json.loads((root / "meta/info.json").read_text())
    features, total = check_info(info, expect, "v2.1", ["total_videos", "total_chunks"])
    episodes = expect["episodes"]
    video = expect["storage"] == "video"
    if info.get("data_path") != "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet":
        problem(f"info.json: data_path {info.get('data_path')}")
    if info.get("total_videos") != (len(episodes) * len(expect["cameras"]) if video else 0):
        problem(f"info.json: total_videos {info.get('total_videos')}")
    rows = [json.loads(line) for line in (root / "meta/episodes.jsonl").read_text().splitlines()]
    if [r["episode_index"] for r in rows] != list(range(len(episodes))):
        problem(f"meta/episodes.jsonl: episode indices {[r['episode_index'] for r in rows]}")
    for r, exp in zip(rows, episodes):
        if r["length"] != exp["length"] or r["tasks"] != [exp["task"]]:
            problem(f"meta/episodes.jsonl: {r['episode_index']} has length {r['length']} tasks {r['tasks']}")
        if len(r.get("dexloop", {}).get("recording_sha256", "")) != 64:
            problem(f"meta/episodes.jsonl: episode {r['episode_index']} has no provenance")
    tasks = [json.loads(line) for line in (root / "meta/tasks.jsonl").read_text().splitlines()]
    if [t["task_index"] for t in tasks] != list(range(len(tasks))) or info.get("total_tasks") != len(tasks):
        problem(f"meta/tasks.jsonl: {tasks}")
    stats = [json.loads(line) for line in (root / "meta/episodes_stats.jsonl").read_text().splitlines()]
    for s, exp in zip(stats, episodes):
        st = s["stats"]
        if st.get("action", {}).get("count") != [exp["length"]]:
            problem(f"episodes_stats: episode {s['episode_index']} action count {st.get('action', {}).get('count')}")
        for cam in expect["cameras"]:
            mean = st.get(f"observation.images.{cam}", {}).get("mean")
            if not (isinstance(mean, list) and len(mean) == 3 and all(len(m) == 1 and len(m[0]) == 1 for m in mean)):
                problem(f"episodes_stats: episode {s['episode_index']} {cam} mean is not (3, 1, 1)")
    cols = {k: [] for k in ["action", "timestamp", "frame_index", "episode_index", "index", "log_time_ns"]}
    ranges = []
    parquet_features = {k for k, f in features.items() if f["dtype"] != "video"}
    for i in range(len(episodes)):
        path = root / info["data_path"].format(episode_chunk=i // info["chunks_size"], episode_index=i)
        if not path.is_file():
            problem(f"no data file {path}")
            return
        table = pq.read_table(path)
        if set(table.column_names) != parquet_features:
            problem(f"{path.name}: columns {sorted(table.column_names)} != features {sorted(parquet_features)}")
        hf = json.loads((table.schema.metadata or {}).get(b"huggingface", b"{}"))
        if set(hf.get("info", {}).get("features", {})) != parquet_features:
            problem(f"{path.name}: Hugging Face schema metadata lists {sorted(hf.get('info', {}).get('features', {}))}")
        t = table.schema.field("action").type
        if not (pa.types.is_fixed_size_list(t) and t.list_size == 54 and t.value_type == pa.float32()):
            problem(f"{path.name}: action has type {t}")
        start = len(cols["action"])
        for k in cols:
            cols[k].extend(table.column(k).to_pylist())
        ranges.append((start, len(cols["action"])))
        for cam in expect["cameras"] if video else []:
            key = f"observation.images.{cam}"
            mp4 = root / info["video_path"].format(episode_chunk=i // info["chunks_size"], video_key=key, episode_index=i)
            if not mp4.is_file():
                problem(f"no video {mp4}")
    if cols["index"] != list(range(total)):
        problem("data: index is not 0..N over the episode files")
    check_rows(cols, episodes, ranges, info["fps"])


def check_pyarrow_v30(root, expect):
    import pyarrow as pa
    import pyarrow.parquet as pq

    info = json.loads((root / "meta/info.json").read_text())
    features, total = check_info(info, expect, "v3.0", [])
    episodes = expect["episodes"]
    video = expect["storage"] == "video"
    for cam in expect["cameras"] if video else []:
        if not (root / f"videos/observation.images.{cam}/chunk-000/file-000.mp4").is_file():
            problem(f"no video for {cam}")
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    if data.num_rows != total:
        problem(f"data: {data.num_rows} rows, expected {total}")
    parquet_features = {k for k, f in features.items() if f["dtype"] != "video"}
    if set(data.column_names) != parquet_features:
        problem(f"data columns {sorted(data.column_names)} != features {sorted(parquet_features)}")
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
    ranges = []
    for i, (row, exp) in enumerate(zip(ep_table, episodes)):
        lo, hi = row["dataset_from_index"], row["dataset_to_index"]
        if row["episode_index"] != i or row["length"] != exp["length"]:
            problem(f"episode {i}: row {row['episode_index']} length {row['length']}, expected {exp['length']}")
        if len(row.get("dexloop/recording_sha256") or "") != 64:
            problem(f"episode {i}: no provenance in meta/episodes")
        ranges.append((lo, hi))
        for cam in expect["cameras"] if video else []:
            key = f"observation.images.{cam}"
            if abs(row[f"videos/{key}/from_timestamp"] - lo / fps) > 1e-9:
                problem(f"episode {i}: {key} from_timestamp {row[f'videos/{key}/from_timestamp']}")
    check_rows(cols, episodes, ranges, fps)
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


# Mean absolute pixel error (values in [0, 1]) allowed between a decoded frame and the recorded
# JPEG it was made from. Measured on the sim cameras: H.264 at CRF 23 stays under 0.01; the frame
# from the other end of an episode is 0.04 to 0.05 off the wrist cameras.
FRAME_TOLERANCE = 0.02


FRAME_ERRORS = []


def recorded_frame(path):
    """A recorded JPEG as LeRobot hands out images: float CHW in [0, 1]."""
    import numpy as np
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"), dtype=np.float32).transpose(2, 0, 1) / 255.0


def check_frame(where, img, recorded, other):
    """`img` (the dataset's frame) must be the `recorded` JPEG, and closer to it than to `other`
    (the episode's other end) where those two differ."""
    import numpy as np

    got = img.numpy()
    err = float(np.abs(got - recorded).mean())
    FRAME_ERRORS.append(err)
    err_other = float(np.abs(got - other).mean())
    apart = float(np.abs(recorded - other).mean())
    if err > FRAME_TOLERANCE:
        problem(f"{where}: frame differs from the recorded JPEG by {err:.4f} (mean abs)")
    elif apart > FRAME_TOLERANCE and not err < err_other:
        problem(f"{where}: frame is closer to the other end of the episode ({err_other:.4f} < {err:.4f})")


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
    if ds.meta.info["codebase_version"] != expect["format"]:
        problem(f"LeRobotDataset: codebase_version {ds.meta.info['codebase_version']}")
    start = 0
    for i, exp in enumerate(episodes):
        ends = [(start, exp["first_action"], 0), (start + exp["length"] - 1, exp["last_action"], 1)]
        for j, want, end in ends:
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
                    continue
                jpegs = exp["frames"][cam]
                check_frame(f"episode {i} item {j} {cam}", img, recorded_frame(jpegs[end]),
                            recorded_frame(jpegs[1 - end]))
            if item["task"] != exp["task"]:
                problem(f"item {j}: task {item['task']!r}, expected {exp['task']!r}")
        start += exp["length"]


def openpi_config():
    """The repack mapping and action horizon docs/openpi.md gives (the document is what is checked)."""
    import ast
    import re

    doc = (Path(__file__).resolve().parents[2] / "docs/openpi.md").read_text()
    repack = re.search(r"RepackTransform\((\{.*?\})\)", doc, re.S)
    horizon = re.search(r"action_horizon=(\d+)", doc)
    if not repack or not horizon:
        problem("docs/openpi.md: no RepackTransform({...}) or action_horizon=N found")
        return None, None
    return ast.literal_eval(repack.group(1)), int(horizon.group(1))


def check_openpi(root, expect):
    """openpi's create_torch_dataset on this folder, then its PromptFromLeRobotTask and the
    RepackTransform of docs/openpi.md: raw actions stack the next H commands; latent targets
    (with --latent) take the frame's chunk as it is."""
    import os
    from lerobot.datasets import lerobot_dataset

    repack, horizon = openpi_config()
    if repack is None:
        return
    repo_id = "dexloop/openpi-check"
    home = Path(os.environ["HF_LEROBOT_HOME"])
    link = home / repo_id
    link.parent.mkdir(parents=True, exist_ok=True)
    if link.is_symlink():
        link.unlink()
    link.symlink_to(root.resolve())
    # openpi reads from $HF_LEROBOT_HOME/<repo_id>; lerobot reads the variable at import.
    if Path(lerobot_dataset.HF_LEROBOT_HOME) != home:
        problem(f"HF_LEROBOT_HOME is {lerobot_dataset.HF_LEROBOT_HOME}, expected {home}")
        return
    meta = lerobot_dataset.LeRobotDatasetMetadata(repo_id)
    latent = "action.latent" in meta.features
    sequence_keys = () if latent else ("action",)
    if latent:
        repack = {**repack, "actions": "action.latent"}
    ds = lerobot_dataset.LeRobotDataset(
        repo_id, delta_timestamps={k: [t / meta.fps for t in range(horizon)] for k in sequence_keys})
    start = 0
    for i, exp in enumerate(expect["episodes"]):
        first, last = dict(ds[start]), dict(ds[start + exp["length"] - 1])
        for item in (first, last):
            item["prompt"] = meta.tasks[int(item["task_index"])]
        missing = [v for v in repack.values() if v not in first]
        if missing:
            problem(f"openpi repack: keys {missing} not in the dataset's items")
            return
        sample = {k: first[v] for k, v in repack.items()}
        if sample["prompt"] != exp["task"]:
            problem(f"openpi: episode {i} prompt {sample['prompt']!r}, expected {exp['task']!r}")
        for k, v in sample.items():
            if k.startswith("observation/image") or k.startswith("observation/wrist"):
                if tuple(v.shape) != (3, expect["height"], expect["width"]):
                    problem(f"openpi: episode {i} {k} shape {tuple(v.shape)}")
        actions = sample["actions"]
        if latent:
            chunk = actions.reshape(horizon, -1)
            if tuple(chunk.shape) != (horizon, 32) or not bool(first["action.latent_valid"]):
                problem(f"openpi: episode {i} latent chunk {tuple(actions.shape)}, valid {first['action.latent_valid']}")
            if bool(last["action.latent_valid"]) or float(last["action.latent"].abs().max()) != 0.0:
                problem(f"openpi: episode {i}'s last frame has a latent chunk marked valid")
        else:
            if tuple(actions.shape) != (horizon, 54) or not close(actions[0].tolist(), exp["first_action"]):
                problem(f"openpi: episode {i} action chunk {tuple(actions.shape)} does not start at its first command")
            pad = first["action_is_pad"]
            if bool(pad[0]) or (exp["length"] >= horizon and bool(pad.any())):
                problem(f"openpi: episode {i} action_is_pad {pad.tolist()}")
            # The last frame's chunk runs past the episode: padded, never the next episode's commands.
            if not bool(last["action_is_pad"][-1]) or not close(last["action"][-1].tolist(), exp["last_action"]):
                problem(f"openpi: episode {i}'s last chunk is not padded with its last command")
        start += exp["length"]


def main():
    checks = {"pyarrow": check_pyarrow, "lerobot": check_lerobot, "openpi": check_openpi}
    if len(sys.argv) != 4 or sys.argv[1] not in checks:
        print(__doc__, file=sys.stderr)
        return 2
    root, expect = Path(sys.argv[2]), json.loads(Path(sys.argv[3]).read_text())
    checks[sys.argv[1]](root, expect)
    for p in PROBLEMS:
        print(p)
    if not PROBLEMS:
        frames = f", frames within {max(FRAME_ERRORS):.4f} of the recorded JPEGs" if FRAME_ERRORS else ""
        print(f"check_lerobot.py {sys.argv[1]}: {root} conforms "
              f"({len(expect['episodes'])} episodes, {sum(e['length'] for e in expect['episodes'])} frames{frames})")
    return 1 if PROBLEMS else 0


if __name__ == "__main__":
    sys.exit(main())
