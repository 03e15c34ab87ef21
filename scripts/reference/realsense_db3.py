"""Writes a RealSense recording with the RealSense SDK itself (pyrealsense2's software device
wrapped in rs.recorder: the SDK's own .db3 writer, a ROS 2 bag in SQLite), then plays it back
through the SDK and saves what the SDK makes of it: the colour frames and depth aligned to
colour by rs.align. watchlearn's tests import the same file and compare (crates/
watchlearn-interop/tests/realsense_db3.rs). Reference only: never in the product path.

    python realsense_db3.py OUT_DIR [--frames N] [--width W] [--height H]

OUT_DIR gets recording.db3 and the SDK's view of it: recorded_color.bin (the frames given to
the recorder, N×H×W×3 uint8), played_color.bin (what playback returns, same layout),
aligned_depth.bin (rs.align to colour, uint16 little-endian, depth units; both for the
framesets playback returned, whose frame numbers reference.json lists) and reference.json
(frames, played_frame_numbers, width, height, depth_units, sdk version), also printed.
"""

import argparse
import datetime
import json
import os
import sys

import numpy as np
import pyrealsense2 as rs


def intrinsics(width, height, fx, fy, ppx, ppy):
    i = rs.intrinsics()
    i.width, i.height = width, height
    i.fx, i.fy, i.ppx, i.ppy = fx, fy, ppx, ppy
    i.model = rs.distortion.brown_conrady
    i.coeffs = [0.0] * 5
    return i


def scene(n, width, height, rng):
    """A textured colour image and a depth map of a tilted plane with a box on it (mm). The
    tilt is the same whatever the size (about 13 cm of depth across the image)."""
    ys, xs = np.mgrid[0:height, 0:width]
    per_px = 64.0 / width
    depth = 600.0 + (2.0 * xs + 1.5 * ys) * per_px + 5.0 * n
    box = (abs(xs - width * 0.55) < width * 0.15) & (abs(ys - height * 0.5) < height * 0.2)
    depth = np.where(box, depth - 120.0, depth)
    depth = depth.astype(np.uint16)
    depth[0:2, 0:3] = 0  # a hole: no reading
    color = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    color[box] = [200, 40, 40]
    return color, depth


def record(path, frames, width, height, seed):
    rng = np.random.default_rng(seed)
    dev = rs.software_device()
    depth_sensor = dev.add_sensor("Depth")
    color_sensor = dev.add_sensor("Color")
    depth_k = intrinsics(width, height, 0.62 * width, 0.62 * width, width / 2 - 0.5, height / 2 - 0.5)
    color_k = intrinsics(width, height, 0.7 * width, 0.7 * width, width / 2 + 0.3, height / 2 - 0.8)

    depth_stream = rs.video_stream()
    depth_stream.type = rs.stream.depth
    depth_stream.index, depth_stream.uid = 0, 0
    depth_stream.width, depth_stream.height, depth_stream.fps = width, height, 30
    depth_stream.bpp, depth_stream.fmt = 2, rs.format.z16
    depth_stream.intrinsics = depth_k
    depth_profile = depth_sensor.add_video_stream(depth_stream)

    color_stream = rs.video_stream()
    color_stream.type = rs.stream.color
    color_stream.index, color_stream.uid = 0, 1
    color_stream.width, color_stream.height, color_stream.fps = width, height, 30
    color_stream.bpp, color_stream.fmt = 3, rs.format.rgb8
    color_stream.intrinsics = color_k
    color_profile = color_sensor.add_video_stream(color_stream)

    depth_units = 0.001
    depth_sensor.add_read_only_option(rs.option.depth_units, depth_units)
    # Depth → colour as on a D435: a 15 mm baseline and a rotation of a few tenths of a degree
    # (column-major, as the SDK keeps it). Not larger: rs.align keeps each depth pixel's own z
    # (the depth camera's), watchlearn writes the point's z in the colour camera, and the two
    # differ by about the rotation times the point's lateral offset.
    angle = 0.004
    c, s = np.cos(angle), np.sin(angle)
    rotation = [c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, c]
    extrinsics = rs.extrinsics()
    extrinsics.rotation = rotation
    extrinsics.translation = [0.015, 0.0002, 0.0001]
    depth_profile.register_extrinsics_to(color_profile, extrinsics)

    recorder = rs.recorder(path, dev)
    depth_sensor.open(depth_profile)
    color_sensor.open(color_profile)
    depth_sensor.start(lambda f: None)
    color_sensor.start(lambda f: None)
    colors = []
    for n in range(frames):
        color, depth = scene(n, width, height, rng)
        colors.append(color)
        stamp_ms = n * 1000.0 / 30
        for sensor, profile, pixels, bpp in (
            (depth_sensor, depth_profile, depth, 2),
            (color_sensor, color_profile, color, 3),
        ):
            frame = rs.software_video_frame()
            frame.pixels = pixels.tobytes()
            frame.bpp = bpp
            frame.stride = width * bpp
            frame.timestamp = stamp_ms
            frame.domain = rs.timestamp_domain.hardware_clock
            frame.frame_number = n
            frame.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(frame)
    depth_sensor.stop()
    color_sensor.stop()
    depth_sensor.close()
    color_sensor.close()
    del recorder
    return np.stack(colors), depth_units, rotation, extrinsics.translation


def play_back(path, frames):
    """The SDK's colour frames and its rs.align-to-colour depth, for every frameset playback
    returns (the pipeline's syncer may leave some out), with their frame numbers."""
    pipeline = rs.pipeline()
    config = rs.config()
    config.enable_device_from_file(path, repeat_playback=False)
    profile = pipeline.start(config)
    playback = profile.get_device().as_playback()
    # The pipeline starts playing in real time, before this can turn it off: frames played
    # meanwhile are dropped when nothing reads them (seen under load). So: paused, not real
    # time, and back to the start.
    playback.pause()
    playback.set_real_time(False)
    playback.seek(datetime.timedelta(0))
    playback.resume()
    align = rs.align(rs.stream.color)
    numbers, colors, aligned = [], [], []
    # Until the file ends (not a fixed count of framesets): under load the syncer hands out
    # more partial framesets, which are skipped below, and a fixed count of tries then left
    # most frames unread.
    for _ in range(frames * 4):
        ok, got = pipeline.try_wait_for_frames(5000)
        if not ok:
            break
        got = align.process(got)
        color, depth = got.get_color_frame(), got.get_depth_frame()
        if not color or not depth or color.get_frame_number() != depth.get_frame_number():
            continue
        numbers.append(int(color.get_frame_number()))
        colors.append(np.asanyarray(color.get_data()).copy())
        aligned.append(np.asanyarray(depth.get_data()).copy())
    pipeline.stop()
    return numbers, np.stack(colors), np.stack(aligned)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("out")
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--width", type=int, default=64)
    parser.add_argument("--height", type=int, default=48)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "recording.db3")
    if os.path.exists(path):
        os.remove(path)
    colors, depth_units, rotation, translation = record(
        path, args.frames, args.width, args.height, args.seed
    )
    played, played_colors, aligned = play_back(path, args.frames)
    colors.astype(np.uint8).tofile(os.path.join(args.out, "recorded_color.bin"))
    played_colors.astype(np.uint8).tofile(os.path.join(args.out, "played_color.bin"))
    aligned.astype("<u2").tofile(os.path.join(args.out, "aligned_depth.bin"))
    reference = {
        "recording": path,
        "frames": int(colors.shape[0]),
        "played_frame_numbers": played,
        "width": args.width,
        "height": args.height,
        "depth_units": depth_units,
        "sdk": rs.__version__,
    }
    with open(os.path.join(args.out, "reference.json"), "w") as f:
        json.dump(reference, f)
    json.dump(reference, sys.stdout)
    print()


if __name__ == "__main__":
    main()
