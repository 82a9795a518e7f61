"""Writes an MP4 or GIF of the camera from an lcm-log, with the tracked target box (green), the other
tracks (yellow), the detections (thin blue), and the frame number and who drove it (the mux source)
drawn on each frame.

    python -m services.tools.record_video LOG.lcmlog --out run.mp4 [--max-frames N] [--fps 25]

Needs a log with camera images (CAMERA_IMAGE): a simulator run with an image backend (--backend cnn,
color or yolo) or a robot run. A run with the oracle backend records detections, not images.
"""
from __future__ import annotations

import sys
from pathlib import Path

import cv2
import lcm
import numpy as np

import aquatrack
from services.detector.core import pixel_state
from services.detector.sort import box_from
from services.runtime import channels as ch
from services.runtime.cli import OneLineParser, missing_file, run_tool
from services.runtime.config import HelpFormatter
from services.runtime.errors import InputError
from services.runtime.messages import decode_image

SOURCE_NAMES = {v: k[len("SOURCE_"):].lower() for k, v in vars(aquatrack.mux_status_t).items()
                if k.startswith("SOURCE_")}


def draw(rgb: np.ndarray, tracks: aquatrack.track_list_t | None, dets: aquatrack.detection_list_t | None,
         frame_seq: int = -1, status: aquatrack.mux_status_t | None = None) -> np.ndarray:
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    h_img = bgr.shape[0]
    label = f"frame {frame_seq}" + (f"  mux: {SOURCE_NAMES.get(status.source, status.source)}" if status else "")
    cv2.putText(bgr, label, (5, h_img - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
    if dets is not None:
        for d in dets.detections:
            cv2.rectangle(bgr, (int(d.x1), int(d.y1)), (int(d.x2), int(d.y2)), (255, 120, 0), 1)
    if tracks is not None:
        w, h = tracks.image_width, tracks.image_height
        for t in tracks.tracks:
            x1, y1, x2, y2 = box_from(pixel_state(t.state, w, h))
            if not np.isfinite(x1):  # no box (area x ratio <= 0): a predicted track gone degenerate
                continue
            colour = (0, 255, 0) if t.id == tracks.target_id else (0, 220, 255)
            cv2.rectangle(bgr, (int(x1), int(y1)), (int(x2), int(y2)), colour, 2)
            cv2.putText(bgr, str(t.id), (int(x1), max(10, int(y1) - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1)
        if tracks.target_lost:
            cv2.putText(bgr, "LOST", (5, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255), 1)
    return bgr


def read_log(path: Path, max_frames: int) -> tuple[list, dict[str, dict[int, object]], set[str]]:
    """The camera frames, the TRACKS, DETECTIONS and MUX_STATUS of each frame, and every channel seen."""
    kinds = {ch.TRACKS: aquatrack.track_list_t, ch.DETECTIONS: aquatrack.detection_list_t,
             ch.MUX_STATUS: aquatrack.mux_status_t}
    by_frame: dict[str, dict[int, object]] = {c: {} for c in kinds}
    images: list[aquatrack.image_t] = []
    seen: set[str] = set()
    for event in lcm.EventLog(str(path), "r"):
        seen.add(event.channel)
        try:
            if event.channel == ch.CAMERA_IMAGE:
                images.append(aquatrack.image_t.decode(event.data))
            elif event.channel in kinds:
                msg = kinds[event.channel].decode(event.data)
                by_frame[event.channel][msg.frame_seq] = msg
        except ValueError:
            continue  # a packet of another type on the channel: skip it
        if max_frames and len(images) >= max_frames:
            break
    return images, by_frame, seen


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m services.tools.record_video", description=__doc__,
                                     formatter_class=HelpFormatter)
    parser.add_argument("log", type=Path, help="lcm-log file")
    parser.add_argument("--out", type=Path, required=True, help="output .mp4 or .gif")
    parser.add_argument("--max-frames", type=int, default=0, help="stop after N frames (0: all)")
    parser.add_argument("--fps", type=float, default=ch.FRAME_RATE_HZ, help="video frame rate [Hz]")
    ns = parser.parse_args(argv)
    if ns.out.suffix.lower() not in (".mp4", ".gif"):
        parser.error("--out must end in .mp4 or .gif")
    if missing_file(ns.log):
        print(f"record_video: {missing_file(ns.log)}", file=sys.stderr)
        return 2
    images, by_frame, seen = read_log(ns.log, ns.max_frames)
    tracks, dets, statuses = (by_frame[c] for c in (ch.TRACKS, ch.DETECTIONS, ch.MUX_STATUS))
    frames = []
    for img in images:
        try:
            rgb = decode_image(img)
        except InputError:
            continue  # a corrupt frame is left out of the video
        frames.append(draw(rgb, tracks.get(img.frame_seq), dets.get(img.frame_seq), img.frame_seq,
                           statuses.get(img.frame_seq)))
    if not frames:
        if ch.CAMERA_IMAGE not in seen and ch.ORACLE_DETECTIONS in seen:
            print(f"record_video: {ns.log} has no camera images: it was recorded with the oracle backend, which "
                  f"publishes detections (ORACLE_DETECTIONS) instead of frames; record a run with --backend cnn "
                  f"(or color, yolo) to get a video", file=sys.stderr)
        else:
            print(f"record_video: {ns.log} has no decodable CAMERA_IMAGE frames (channels: "
                  f"{', '.join(sorted(seen)) or 'none'})", file=sys.stderr)
        return 1
    ns.out.parent.mkdir(parents=True, exist_ok=True)
    if ns.out.suffix.lower() == ".mp4":
        h, w = frames[0].shape[:2]
        writer = cv2.VideoWriter(str(ns.out), cv2.VideoWriter_fourcc(*"mp4v"), ns.fps, (w, h))
        for f in frames:
            writer.write(f)
        writer.release()
    else:
        from PIL import Image

        pil = [Image.fromarray(cv2.cvtColor(f, cv2.COLOR_BGR2RGB)) for f in frames]
        pil[0].save(ns.out, save_all=True, append_images=pil[1:], duration=int(1000 / ns.fps), loop=0)
    print(f"wrote {len(frames)} frames to {ns.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "record_video"))
