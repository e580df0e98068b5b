#!/usr/bin/env python3
"""Stream Vive tracker poses from SteamVR/OpenVR to dexloop as UDP tracker datagrams.

Format: devices/PROTOCOLS.md, "Tracker datagrams (UDP)" (magic DXTK, version 1). Standard library
only, plus `pyopenvr` (`pip install openvr`) for the real mode. See devices/bridges/README.md.
About once a second SteamVR is reported to the station (a device report, "Device reports"):
connected with the trackers it sees, or absent in OpenVR's words. --auth-key seals every datagram
with the rig's trackers.auth_key.

    python3 openvr_udp_bridge.py --to 127.0.0.1:9871 --rate 250
    python3 openvr_udp_bridge.py --to 127.0.0.1:9871 --fake LHR-0A1B2C3D LHR-4E5F6A7B --seconds 5
"""

import argparse
import math
import socket
import struct
import sys
import time
import zlib

from dexloop_link import Link, encode_report

MAGIC = b"DXTK"
VERSION = 1


def encode(serial, valid, device_time_us, position_m, quat_xyzw):
    s = serial.encode("utf-8")
    if not 1 <= len(s) <= 64:
        raise ValueError(f"tracker serial {serial!r} must be 1..64 bytes")
    body = MAGIC + struct.pack("<BBBBQ3d4d", VERSION, 1 if valid else 0, len(s), 0, device_time_us,
                               *position_m, *quat_xyzw) + s
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def matrix_to_quat_xyzw(m):
    """Rotation part of a row-major 3x4 OpenVR matrix to a unit quaternion (x, y, z, w)."""
    r00, r01, r02 = m[0][0], m[0][1], m[0][2]
    r10, r11, r12 = m[1][0], m[1][1], m[1][2]
    r20, r21, r22 = m[2][0], m[2][1], m[2][2]
    tr = r00 + r11 + r22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    return (x, y, z, w)


def now_us():
    return time.monotonic_ns() // 1000


def report(send, state, message):
    send(encode_report({"device": "openvr", "state": state, "message": message}))


def run_fake(send, serials, rate, seconds):
    t0 = time.monotonic()
    period = 1.0 / rate
    k = 0
    while seconds is None or time.monotonic() - t0 < seconds:
        t = time.monotonic() - t0
        for i, serial in enumerate(serials):
            pos = (0.4 + 0.05 * math.cos(t), (0.25 if i % 2 == 0 else -0.25) + 0.05 * math.sin(t), 1.0)
            send(encode(serial, True, now_us(), pos, (0.0, 0.0, 0.0, 1.0)))
        k += 1
        time.sleep(max(0.0, t0 + k * period - time.monotonic()))


def run_openvr(send, rate, seconds, retry_s):
    """Stream SteamVR's trackers; while SteamVR is not there, say so in OpenVR's words and try
    again every `retry_s`. Nothing OpenVR raises stops the bridge."""
    try:
        import openvr  # pip install openvr
    except ImportError:
        print("openvr_udp_bridge.py: the OpenVR bindings are missing: pip install openvr", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    running = lambda: seconds is None or time.monotonic() - t0 < seconds  # noqa: E731
    while running():
        try:
            system = openvr.init(openvr.VRApplication_Other)
        except Exception as e:  # openvr.error_code.InitError_*: SteamVR not installed or not running
            why = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            print(f"trackers: absent: {why}", file=sys.stderr, flush=True)
            report(send, "absent", why)
            time.sleep(min(retry_s, max(0.0, seconds - (time.monotonic() - t0))) if seconds is not None else retry_s)
            continue
        try:
            stream_openvr(openvr, system, send, rate, running)
        except Exception as e:
            print(f"trackers: lost: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
            report(send, "absent", f"lost: {type(e).__name__}: {e}")
        finally:
            openvr.shutdown()
    return 0


def stream_openvr(openvr, system, send, rate, running):
    t0 = time.monotonic()
    period = 1.0 / rate
    k, next_report, seen = 0, t0, set()
    while running():
        if time.monotonic() >= next_report:
            next_report += 1.0
            report(send, "connected", f"{len(seen)} trackers: {', '.join(sorted(seen)) or 'none'}")
            seen = set()
        poses = system.getDeviceToAbsoluteTrackingPose(openvr.TrackingUniverseStanding, 0,
                                                       openvr.k_unMaxTrackedDeviceCount)
        stamp = now_us()
        for i in range(openvr.k_unMaxTrackedDeviceCount):
            if system.getTrackedDeviceClass(i) != openvr.TrackedDeviceClass_GenericTracker:
                continue
            serial = system.getStringTrackedDeviceProperty(i, openvr.Prop_SerialNumber_String)
            p = poses[i]
            m = p.mDeviceToAbsoluteTracking
            valid = bool(p.bPoseIsValid) and p.eTrackingResult == openvr.TrackingResult_Running_OK
            pos = (m[0][3], m[1][3], m[2][3])
            q = matrix_to_quat_xyzw(m) if valid else (0.0, 0.0, 0.0, 1.0)
            seen.add(serial)
            send(encode(serial, valid, stamp, pos, q))
        k += 1
        time.sleep(max(0.0, t0 + k * period - time.monotonic()))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--to", default="127.0.0.1:9871", help="dexloop's trackers.bind address")
    ap.add_argument("--rate", type=float, default=250.0, help="poses per second per tracker")
    ap.add_argument("--seconds", type=float, default=None, help="stop after this long")
    ap.add_argument("--fake", nargs="+", metavar="SERIAL", help="send synthetic poses for these serials")
    ap.add_argument("--retry-s", type=float, default=1.0, help="seconds between tries to reach SteamVR")
    ap.add_argument("--auth-key", help="the link's key file (the rig's trackers.auth_key)")
    a = ap.parse_args()
    host, port = a.to.rsplit(":", 1)
    to = (host, int(port))
    try:
        link = Link(a.auth_key)
    except (OSError, ValueError) as e:
        print(f"openvr_udp_bridge.py: --auth-key: {e}", file=sys.stderr)
        return 2
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    send = lambda payload: sock.sendto(link.seal(payload), to)  # noqa: E731
    if a.fake:
        run_fake(send, a.fake, a.rate, a.seconds)
    else:
        return run_openvr(send, a.rate, a.seconds, a.retry_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
