#!/usr/bin/env python3
"""Cross-check of `watchlearn export lerobot` with LeRobot's own loader (reference script, not
the product path). Loads DATASET with lerobot's `LeRobotDataset` (offline) and compares it with
the watchlearn episodes it came from: episode count and lengths, every frame's action (the
episode's recorded action; zeros on the last frame), image pixels and TCP state.

Run with the separate LeRobot venv (scripts/setup-lerobot):
  .venv-lerobot/bin/python scripts/lerobot-check.py DATASET EPISODE... [--images rgb|translated]
Prints one summary line per check and exits non-zero on the first mismatch.
"""
import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402
import lerobot  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402


def fail(msg):
    print(f"MISMATCH: {msg}")
    sys.exit(1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", type=Path)
    ap.add_argument("episodes", type=Path, nargs="+")
    ap.add_argument("--images", default="rgb")
    args = ap.parse_args()

    ds = LeRobotDataset("watchlearn/check", root=args.dataset)
    print(f"lerobot {lerobot.__version__}: loaded {args.dataset} (codebase "
          f"{ds.meta.info['codebase_version']}): {ds.num_episodes} episodes, {len(ds)} frames, "
          f"fps {ds.fps}")
    if ds.num_episodes != len(args.episodes):
        fail(f"{ds.num_episodes} episodes, expected {len(args.episodes)}")

    start = 0
    frames_checked = 0
    max_action_err = 0.0
    max_state_err = 0.0
    for e, ep_dir in enumerate(args.episodes):
        meta = json.loads((ep_dir / "meta.json").read_text())
        records = [json.loads(l) for l in (ep_dir / "frames.jsonl").read_text().splitlines() if l.strip()]
        n = len(records)
        frm = int(ds.meta.episodes["dataset_from_index"][e])
        to = int(ds.meta.episodes["dataset_to_index"][e])
        if (frm, to) != (start, start + n):
            fail(f"episode {e}: rows {frm}..{to}, expected {start}..{start + n}")
        cameras = [c["name"] for c in meta["cameras"]]
        for i, rec in enumerate(records):
            item = ds[start + i]
            if int(item["episode_index"]) != e or int(item["frame_index"]) != i:
                fail(f"row {start + i}: episode {int(item['episode_index'])} frame {int(item['frame_index'])}")
            want = np.array(rec.get("action", [0.0] * len(meta["action_names"])), dtype=np.float32)
            got = item["action"].numpy()
            if got.shape != want.shape or not np.array_equal(got, want):
                fail(f"episode {e} frame {i}: action {got} != {want}")
            max_action_err = max(max_action_err, float(np.abs(got - want).max()))
            if "observation.state" in item:
                pos = rec["ee"]["pos"] + ([rec["theta"]] if len(meta["action_names"]) == 4 else [])
                err = float(np.abs(item["observation.state"].numpy() - np.array(pos, dtype=np.float32)).max())
                if err > 0:
                    fail(f"episode {e} frame {i}: state differs by {err}")
                max_state_err = max(max_state_err, err)
            for cam in cameras:
                png = np.asarray(Image.open(ep_dir / cam / args.images / f"{i:06d}.png").convert("RGB"))
                img = item[f"observation.images.{cam}"]
                pixels = np.round(img.numpy().transpose(1, 2, 0) * 255).astype(np.uint8)
                if pixels.shape != png.shape or not np.array_equal(pixels, png):
                    fail(f"episode {e} frame {i} camera {cam}: pixels differ")
            frames_checked += 1
        if item["task"] != {"place": "place the held object on the raised target",
                            "pour": "pour the particles from the cup into the tray"}.get(meta["task"], meta["task"]):
            fail(f"episode {e}: task {item['task']!r}")
        print(f"episode {e}: {n} frames, rows {frm}..{to}, cameras {cameras}: actions, state, "
              f"pixels equal; task {item['task']!r}")
        start += n
    if len(ds) != start:
        fail(f"{len(ds)} frames, episodes hold {start}")
    print(f"OK: {frames_checked} frames equal (max |action diff| {max_action_err}, "
          f"max |state diff| {max_state_err}); stats keys: {sorted(ds.meta.stats.keys())}")


if __name__ == "__main__":
    main()
