#!/usr/bin/env python3
"""Stream Wuji Gloves to dexloop's UDP glove receiver (`[gloves] kind = "udp"`).

Each glove is found by its side through Wuji's official SDK (`pip install wuji-sdk`):
`SdkManager.connect(handedness=...)`. Its hand skeleton (21 MediaPipe landmarks) is turned into
the 20 Wuji Hand joint angles by the SDK's own retargeter (`RetargetSession`, firmware order:
thumb_joint1..4, index_joint1..4, ..., pinky_joint4, radians), which is dexloop's hand layout, so
the station's glove calibration starts from the identity. Every sample goes out as one glove
frame, version 2 (devices/PROTOCOLS.md, "Glove frames"): the hand, a sequence number per hand,
the glove's own capture time (the skeleton header's timestamp_us), the 20 angles and a confidence
per joint (the landmark's confidence at the joint's far end).

About once a second, and whenever it changes, each glove is reported to the station (a device
report, devices/PROTOCOLS.md "Device reports"): connected or absent in the SDK's own words, its
serial number, firmware and hardware versions, stream errors as alerts. When the station asks
(`dexloop calibrate`, or the console's calibration button, on a rig with `gloves.kind = "wuji"`),
the bridge runs the SDK's own glove calibration (`WujiGlove.calibrate_blocking`) and reports its
feedback step by step, then the result or the SDK's error.

A glove that is not there is reported with the SDK's own error text and tried again every
--retry-s; a glove that drops out is reconnected the same way. Nothing the SDK raises stops the
bridge. Without hardware, --replay FILE streams recorded landmarks instead (a JSON list of frames,
each {"side": "left"|"right", "keypoints": 21 x [x, y, z]}, optionally "timestamp_us"), through the
same retargeter. With --auth-key the link is sealed both ways (the station's gloves.auth_key).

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

from dexloop_link import Link, LinkRefused, calibration_progress, decode_calibrate_request, encode_report

os.environ.setdefault("WUJI_TELEMETRY_DISABLE", "1")

SYNC = b"\xd5\x47"
VERSION = 2  # with the glove's own capture time
REPORT_PERIOD_S = 1.0
HAND = {"left": 0, "right": 1}
JOINTS = 20
# MediaPipe landmarks of each finger, base to tip; a Wuji joint k of a finger takes the confidence
# of landmark k (its far end).
FINGER_LANDMARKS = [[1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11, 12], [13, 14, 15, 16], [17, 18, 19, 20]]


def encode(side, sequence, device_time_us, angles, confidence):
    """One glove frame, version 2 (182 bytes, little-endian)."""
    if len(angles) != JOINTS or len(confidence) != JOINTS:
        raise ValueError(f"a frame needs {JOINTS} angles and confidences")
    body = struct.pack("<BBHIQ", VERSION, HAND[side], 8 + 2 * 4 * JOINTS, sequence & 0xFFFFFFFF, device_time_us)
    body += struct.pack(f"<{JOINTS}f", *angles) + struct.pack(f"<{JOINTS}f", *confidence)
    return SYNC + body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def joint_confidence(landmark_confidence):
    """Per Wuji joint (finger-major), the confidence of the landmark at its far end, in 0..1."""
    out = []
    for landmarks in FINGER_LANDMARKS:
        out.extend(min(1.0, max(0.0, float(landmark_confidence[i]))) for i in landmarks)
    return out


class Sender:
    """Frames and reports for both hands, numbered per hand, to one station, sealed if keyed."""

    def __init__(self, to, link):
        host, port = to.rsplit(":", 1)
        self.to = (host, int(port))
        self.link = link
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if host in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
        self.sequence = {"left": 0, "right": 0}
        self.sent = {"left": 0, "right": 0}
        self.lock = threading.Lock()

    def send(self, side, angles, confidence, device_time_us=None):
        angles = [float(a) for a in angles]
        if any(a != a or a in (float("inf"), float("-inf")) for a in angles):
            return  # the station rejects non-finite frames; do not send one
        if device_time_us is None:
            device_time_us = time.monotonic_ns() // 1000
        with self.lock:
            frame = self.link.seal(encode(side, self.sequence[side], int(device_time_us), angles, confidence))
            self.sequence[side] += 1
            self.sent[side] += 1
        self.sock.sendto(frame, self.to)

    def report(self, report):
        with self.lock:
            datagram = self.link.seal(encode_report(report))
        self.sock.sendto(datagram, self.to)


class GloveState:
    """What the station is told of one glove: its report, and the glove object to calibrate."""

    def __init__(self, side, sender):
        self.side, self.sender = side, sender
        self.lock = threading.Lock()
        self.glove = None
        self.tried = threading.Event()  # the first connection attempt is over: the report says something
        self.report = {"device": "wuji_glove", "side": side, "state": "absent", "message": "not connected yet", "alerts": []}

    def update(self, **fields):
        self.tried.set()
        with self.lock:
            changed = any(self.report.get(k) != v for k, v in fields.items())
            self.report.update(fields)
            report = dict(self.report)
        if changed:
            self.sender.report(report)

    def send_report(self):
        if not self.tried.is_set():
            return
        with self.lock:
            report = dict(self.report)
        self.sender.report(report)


def identity(glove):
    """Serial, firmware and hardware versions, as far as the SDK gives them."""
    def read(f):
        try:
            return str(f())
        except Exception:
            return None
    return {
        "serial": getattr(glove, "serial_number", None) or read(lambda: glove.sn().get()),
        "firmware": read(lambda: glove.version().get()),
        "hardware": read(lambda: glove.hw_version().get()),
    }


def calibrate(state, request_id, timeout_s):
    """Run the SDK's glove calibration for `state`'s glove, reporting each feedback to the station."""
    state.tried.wait(10.0)  # a request right at start waits for the first attempt's verdict
    glove = state.glove
    if glove is None:
        why = state.report.get("message") or "not connected"
        state.update(calibration={"request_id": request_id, "state": "failed", "result": f"the {state.side} glove is {state.report['state']}: {why}"})
        return
    state.update(state="calibrating", calibration={"request_id": request_id, "state": "running", "step_name": "starting"})

    def on_feedback(feedback):
        state.update(calibration=calibration_progress(request_id, feedback))

    try:
        result = glove.calibrate_blocking(on_feedback=on_feedback, timeout_s=timeout_s)
        done = f"{result.get('poses_collected', 0)} poses, hand model {result.get('calibrated_urdf', '?')}"
        state.update(state="connected", calibration={"request_id": request_id, "state": "done", "result": done})
    except Exception as e:  # the SDK's error text is what the operator needs
        state.update(state="connected", calibration={"request_id": request_id, "state": "failed", "result": f"{type(e).__name__}: {e}"})


def serve_requests(states, sender, args, stop):
    """Answer the station's calibration requests (sealed when the link is keyed)."""
    sender.sock.settimeout(0.1)
    while not stop.is_set():
        try:
            data, _ = sender.sock.recvfrom(2048)
        except (socket.timeout, BlockingIOError):
            continue
        except OSError:
            continue
        try:
            request = decode_calibrate_request(sender.link.open(data))
        except LinkRefused as e:
            print(f"request refused: {e}", file=sys.stderr, flush=True)
            continue
        if request is None or request[0] not in states:
            continue
        side, request_id = request
        print(f"glove {side}: calibration requested ({request_id})", file=sys.stderr, flush=True)
        threading.Thread(target=calibrate, args=(states[side], request_id, args.calibration_timeout_s), daemon=True).start()


def report_periodically(states, stop):
    while not stop.wait(REPORT_PERIOD_S):
        for state in states.values():
            state.send_report()


def retargeter(wuji, model, side):
    hand_model = getattr(wuji.HandModel, model)
    handedness = wuji.Handedness.Left if side == "left" else wuji.Handedness.Right
    return wuji.RetargetSession.for_hand(hand_model, handedness)


def replay(wuji, args, sender, states):
    frames = json.loads(open(args.replay).read())
    sessions = {side: retargeter(wuji, args.model, side) for side in args.sides}
    for state in states.values():
        state.update(state="connected", message=f"replaying {os.path.basename(args.replay)} (no glove: calibration cannot run)")
    period = 1.0 / args.rate
    for frame in frames:
        side = frame["side"]
        if side not in sessions:
            continue
        angles = sessions[side].step(frame["keypoints"])
        sender.send(side, list(angles), joint_confidence(frame.get("confidence", [1.0] * 21)), frame.get("timestamp_us"))
        time.sleep(period)


def stream_glove(wuji, args, sender, state, stop):
    """Connect the glove of `state.side`, stream it until it drops or `stop`, and try again."""
    side = state.side
    name = f"dexloop-glove-{side}"
    handedness = wuji.Handedness.Left if side == "left" else wuji.Handedness.Right
    options = wuji.ConnectOptions(timeout_ms=int(args.retry_s * 1000), retry_count=0)
    while not stop.is_set():
        try:
            glove = wuji.SdkManager.instance().connect(handedness=handedness, device_name=name, options=options)
        except Exception as e:  # the SDK raises WujiException subclasses; none may stop the bridge
            print(f"glove {side}: absent: {e}", file=sys.stderr, flush=True)
            state.glove = None
            state.update(state="absent", message=str(e), serial=None, firmware=None, hardware=None)
            stop.wait(args.retry_s)
            continue
        if not hasattr(glove, "hand_skeleton"):
            glove = wuji.WujiGlove(glove)  # connect() may hand back the generic device
        print(f"glove {side}: connected ({glove!r})", file=sys.stderr, flush=True)
        state.glove = glove
        state.update(state="connected", message=None, alerts=[], **identity(glove))
        session = retargeter(wuji, args.model, side)
        lost = threading.Event()

        def on_skeleton(skeleton, session=session):
            try:
                keypoints = [list(j.pose.position)[:3] for j in skeleton.joints]
                confidence = [j.confidence for j in skeleton.joints]
                device_time_us = getattr(getattr(skeleton, "header", None), "timestamp_us", None)
                sender.send(side, list(session.step(keypoints)), joint_confidence(confidence), device_time_us)
            except Exception as e:
                print(f"glove {side}: bad skeleton frame: {e}", file=sys.stderr, flush=True)

        def on_error(message):
            print(f"glove {side}: stream error: {message}", file=sys.stderr, flush=True)
            state.update(state="fault", message=f"stream error: {message}", alerts=[str(message)])
            lost.set()

        try:
            subscription = glove.hand_skeleton().subscribe_with_callback(on_skeleton, on_error)
        except Exception as e:
            print(f"glove {side}: cannot subscribe: {e}", file=sys.stderr, flush=True)
            state.update(state="fault", message=f"cannot subscribe to the hand skeleton: {e}")
            stop.wait(args.retry_s)
            continue
        while not stop.is_set() and not lost.is_set():
            stop.wait(0.1)
        del subscription
        state.glove = None


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--to", required=True, help="the station's glove receiver, host:port")
    parser.add_argument("--sides", nargs="+", default=["left", "right"], choices=["left", "right"])
    parser.add_argument("--model", default="WujiHand", choices=["WujiHand", "WujiHand2"], help="the robot hand to retarget to")
    parser.add_argument("--retry-s", type=float, default=1.0, help="seconds between tries to reach an absent glove")
    parser.add_argument("--seconds", type=float, default=None, help="stop after this long (default: run until killed)")
    parser.add_argument("--replay", help="stream recorded landmarks from this JSON file instead of the gloves")
    parser.add_argument("--rate", type=float, default=60.0, help="frames per second of --replay")
    parser.add_argument("--auth-key", help="the link's key file (the station's gloves.auth_key)")
    parser.add_argument("--calibration-timeout-s", type=float, default=900.0, help="the SDK calibration's own time limit")
    args = parser.parse_args()
    try:
        import wuji_sdk as wuji
    except ImportError:
        print("wuji_glove_udp_bridge.py: the official SDK is missing: pip install wuji-sdk", file=sys.stderr)
        return 2
    try:
        link = Link(args.auth_key)
    except (OSError, ValueError) as e:
        print(f"wuji_glove_udp_bridge.py: --auth-key: {e}", file=sys.stderr)
        return 2
    sender = Sender(args.to, link)
    states = {side: GloveState(side, sender) for side in args.sides}
    stop = threading.Event()
    helpers = [
        threading.Thread(target=serve_requests, args=(states, sender, args, stop), daemon=True),
        threading.Thread(target=report_periodically, args=(states, stop), daemon=True),
    ]
    for t in helpers:
        t.start()
    if args.replay:
        replay(wuji, args, sender, states)
        if args.seconds is not None:
            stop.wait(args.seconds)  # keep answering (a calibration request) after the frames
    else:
        threads = [threading.Thread(target=stream_glove, args=(wuji, args, sender, states[s], stop), daemon=True) for s in args.sides]
        for t in threads:
            t.start()
        try:
            stop.wait(args.seconds) if args.seconds is not None else stop.wait()
        except KeyboardInterrupt:
            pass
        stop.set()
        for t in threads:
            t.join(timeout=2.0 * args.retry_s + 1.0)
    stop.set()
    print(f"sent {sender.sent}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
