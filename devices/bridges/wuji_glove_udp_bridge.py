#!/usr/bin/env python3
"""Stream Wuji Gloves to dexloop's UDP glove receiver (`[gloves] kind = "udp"`).

Each glove is found by its side through Wuji's official SDK (`pip install wuji-sdk`):
`SdkManager.connect(handedness=...)`. Its hand skeleton (21 MediaPipe landmarks) is turned into
the 20 Wuji Hand joint angles by the SDK's own retargeter (`RetargetSession`, firmware order:
thumb_joint1..4, index_joint1..4, ..., pinky_joint4, radians), which is dexloop's hand layout, so
the station's glove calibration starts from the identity. Every sample goes out as one glove
frame, version 1 (devices/PROTOCOLS.md, "Glove frames"): the hand, a sequence number per hand,
the 20 angles and a confidence per joint (the landmark's confidence at the joint's far end).

A glove that is not there is reported with the SDK's own error text and tried again every
--retry-s; a glove that drops out is reconnected the same way. Nothing the SDK raises stops the
bridge. Without hardware, --replay FILE streams recorded landmarks instead (a JSON list of frames,
each {"side": "left"|"right", "keypoints": 21 x [x, y, z]}), through the same retargeter.

    python3 devices/bridges/wuji_glove_udp_bridge.py --to 127.0.0.1:9872
    python3 devices/bridges/wuji_glove_udp_bridge.py --to 127.0.0.1:9872 --replay frames.json --rate 60
"""

import argparse
import json
import os
import socket
import struct
import sys
import threading
import time
import zlib

os.environ.setdefault("WUJI_TELEMETRY_DISABLE", "1")

SYNC = b"\xd5\x47"
VERSION = 1
HAND = {"left": 0, "right": 1}
JOINTS = 20
# MediaPipe landmarks of each finger, base to tip; a Wuji joint k of a finger takes the confidence
# of landmark k (its far end).
FINGER_LANDMARKS = [[1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11, 12], [13, 14, 15, 16], [17, 18, 19, 20]]


def encode(side, sequence, angles, confidence):
    """One glove frame, version 1 (174 bytes, little-endian)."""
    if len(angles) != JOINTS or len(confidence) != JOINTS:
        raise ValueError(f"a frame needs {JOINTS} angles and confidences")
    body = struct.pack("<BBHI", VERSION, HAND[side], 2 * 4 * JOINTS, sequence & 0xFFFFFFFF)
    body += struct.pack(f"<{JOINTS}f", *angles) + struct.pack(f"<{JOINTS}f", *confidence)
    return SYNC + body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def joint_confidence(landmark_confidence):
    """Per Wuji joint (finger-major), the confidence of the landmark at its far end, in 0..1."""
    out = []
    for landmarks in FINGER_LANDMARKS:
        out.extend(min(1.0, max(0.0, float(landmark_confidence[i]))) for i in landmarks)
    return out


class Sender:
    """Frames for both hands, numbered per hand, to one station."""

    def __init__(self, to):
        host, port = to.rsplit(":", 1)
        self.to = (host, int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sequence = {"left": 0, "right": 0}
        self.sent = {"left": 0, "right": 0}
        self.lock = threading.Lock()

    def send(self, side, angles, confidence):
        angles = [float(a) for a in angles]
        if any(a != a or a in (float("inf"), float("-inf")) for a in angles):
            return  # the station rejects non-finite frames; do not send one
        with self.lock:
            frame = encode(side, self.sequence[side], angles, confidence)
            self.sequence[side] += 1
            self.sent[side] += 1
        self.sock.sendto(frame, self.to)


def retargeter(wuji, model, side):
    hand_model = getattr(wuji.HandModel, model)
    handedness = wuji.Handedness.Left if side == "left" else wuji.Handedness.Right
    return wuji.RetargetSession.for_hand(hand_model, handedness)


def replay(wuji, args, sender):
    frames = json.loads(open(args.replay).read())
    sessions = {side: retargeter(wuji, args.model, side) for side in args.sides}
    period = 1.0 / args.rate
    for frame in frames:
        side = frame["side"]
        if side not in sessions:
            continue
        angles = sessions[side].step(frame["keypoints"])
        sender.send(side, list(angles), joint_confidence(frame.get("confidence", [1.0] * 21)))
        time.sleep(period)


def stream_glove(wuji, args, sender, side, stop):
    """Connect the glove of `side`, stream it until it drops or `stop`, and try again."""
    name = f"dexloop-glove-{side}"
    handedness = wuji.Handedness.Left if side == "left" else wuji.Handedness.Right
    options = wuji.ConnectOptions(timeout_ms=int(args.retry_s * 1000), retry_count=0)
    while not stop.is_set():
        try:
            glove = wuji.SdkManager.instance().connect(handedness=handedness, device_name=name, options=options)
        except Exception as e:  # the SDK raises WujiException subclasses; none may stop the bridge
            print(f"glove {side}: absent: {e}", file=sys.stderr, flush=True)
            stop.wait(args.retry_s)
            continue
        if not hasattr(glove, "hand_skeleton"):
            glove = wuji.WujiGlove(glove)  # connect() may hand back the generic device
        print(f"glove {side}: connected ({glove!r})", file=sys.stderr, flush=True)
        session = retargeter(wuji, args.model, side)
        lost = threading.Event()

        def on_skeleton(skeleton, session=session):
            try:
                keypoints = [list(j.pose.position)[:3] for j in skeleton.joints]
                confidence = [j.confidence for j in skeleton.joints]
                sender.send(side, list(session.step(keypoints)), joint_confidence(confidence))
            except Exception as e:
                print(f"glove {side}: bad skeleton frame: {e}", file=sys.stderr, flush=True)

        def on_error(message):
            print(f"glove {side}: stream error: {message}", file=sys.stderr, flush=True)
            lost.set()

        try:
            subscription = glove.hand_skeleton().subscribe_with_callback(on_skeleton, on_error)
        except Exception as e:
            print(f"glove {side}: cannot subscribe: {e}", file=sys.stderr, flush=True)
            stop.wait(args.retry_s)
            continue
        while not stop.is_set() and not lost.is_set():
            stop.wait(0.1)
        del subscription


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--to", required=True, help="the station's glove receiver, host:port")
    parser.add_argument("--sides", nargs="+", default=["left", "right"], choices=["left", "right"])
    parser.add_argument("--model", default="WujiHand", choices=["WujiHand", "WujiHand2"], help="the robot hand to retarget to")
    parser.add_argument("--retry-s", type=float, default=1.0, help="seconds between tries to reach an absent glove")
    parser.add_argument("--seconds", type=float, default=None, help="stop after this long (default: run until killed)")
    parser.add_argument("--replay", help="stream recorded landmarks from this JSON file instead of the gloves")
    parser.add_argument("--rate", type=float, default=60.0, help="frames per second of --replay")
    args = parser.parse_args()
    try:
        import wuji_sdk as wuji
    except ImportError:
        print("wuji_glove_udp_bridge.py: the official SDK is missing: pip install wuji-sdk", file=sys.stderr)
        return 2
    sender = Sender(args.to)
    if args.replay:
        replay(wuji, args, sender)
    else:
        stop = threading.Event()
        threads = [threading.Thread(target=stream_glove, args=(wuji, args, sender, s, stop), daemon=True) for s in args.sides]
        for t in threads:
            t.start()
        try:
            stop.wait(args.seconds) if args.seconds is not None else stop.wait()
        except KeyboardInterrupt:
            pass
        stop.set()
        for t in threads:
            t.join(timeout=2.0 * args.retry_s + 1.0)
    print(f"sent {sender.sent}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
