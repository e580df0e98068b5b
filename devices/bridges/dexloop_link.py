"""What every dexloop bridge shares on its UDP link (devices/PROTOCOLS.md): the shared-key trailer
("Authenticated datagrams"), device reports and the calibration request ("Device reports").

A keyed link appends 44 bytes to each datagram: b"DXA1", a u64 counter that only grows (started
at the wall clock in ns, so a restarted bridge continues above its old counters) and an
HMAC-SHA256 over everything before the tag. The receiving side checks the tag in constant time and
the counter against a 64-wide window, as the station does.
"""

import hashlib
import hmac
import json
import os
import stat
import struct
import time
import zlib

AUTH_MAGIC = b"DXA1"
TRAILER_LEN = 4 + 8 + 32
REPLAY_WINDOW = 64
REPORT_MAGIC = b"DXDS"
CALIBRATE_MAGIC = b"DXCR"
MAX_REPORT_JSON = 1200


class LinkRefused(Exception):
    """A datagram refused on a keyed link (the reason is the message)."""


def load_key(path):
    """The key in `path`: `#` comments and one line of 64 to 128 hex digits, not readable by others."""
    mode = os.stat(path).st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(f"key file {path} is readable by other users (mode {mode & 0o777:o}); run `chmod 600 {path}`")
    lines = [l.strip() for l in open(path).read().splitlines()]
    lines = [l for l in lines if l and not l.startswith("#")]
    if len(lines) != 1:
        raise ValueError(f"key file {path}: want one key line (64 to 128 hex digits), found {len(lines)}")
    try:
        key = bytes.fromhex(lines[0])
    except ValueError:
        raise ValueError(f"key file {path}: the key line is not an even number of hex digits") from None
    if not 32 <= len(key) <= 64:
        raise ValueError(f"key file {path}: a key has 32 to 64 bytes, this one {len(key)}")
    return key


class Sealer:
    """Appends the trailer; counters start at the wall clock in ns."""

    def __init__(self, key):
        self.key, self.counter = key, time.time_ns()

    def seal(self, payload):
        signed = payload + AUTH_MAGIC + struct.pack("<Q", self.counter)
        self.counter += 1
        return signed + hmac.new(self.key, signed, hashlib.sha256).digest()


class Opener:
    """Checks the trailer and the replay window; returns the payload or raises LinkRefused."""

    def __init__(self, key):
        self.key, self.newest, self.seen = key, None, set()

    def open(self, datagram):
        if len(datagram) < TRAILER_LEN or datagram[-TRAILER_LEN:-TRAILER_LEN + 4] != AUTH_MAGIC:
            raise LinkRefused(f"unauthenticated datagram ({len(datagram)} bytes, no {TRAILER_LEN}-byte trailer)")
        signed, tag = datagram[:-32], datagram[-32:]
        if not hmac.compare_digest(hmac.new(self.key, signed, hashlib.sha256).digest(), tag):
            raise LinkRefused("forged datagram (its HMAC does not match the link key)")
        counter = struct.unpack("<Q", signed[-8:])[0]
        if self.newest is not None:
            if counter in self.seen or counter == self.newest:
                raise LinkRefused(f"replayed datagram (counter {counter} already accepted)")
            if counter < self.newest - REPLAY_WINDOW:
                raise LinkRefused(f"datagram too old (counter {counter}, newest {self.newest})")
        if self.newest is None or counter > self.newest:
            self.newest = counter
        self.seen.add(counter)
        self.seen = {c for c in self.seen if c >= self.newest - REPLAY_WINDOW}
        return signed[: -TRAILER_LEN + 32]


class Link:
    """One UDP socket's sealing and opening: a no-op pair on an unkeyed link."""

    def __init__(self, key_path=None):
        key = load_key(key_path) if key_path else None
        self.sealer = Sealer(key) if key else None
        self.opener = Opener(key) if key else None

    def seal(self, payload):
        return self.sealer.seal(payload) if self.sealer else payload

    def open(self, datagram):
        return self.opener.open(datagram) if self.opener else datagram


def encode_report(report):
    """A device report datagram: b"DXDS", version 1, a reserved byte, u16 JSON length, JSON, CRC-32.

    `report` is a dict: device, side, state (connected | absent | fault | calibrating), serial,
    firmware, hardware, message (the SDK's own words), alerts (list), calibration (dict or None).
    Long texts are cut so the datagram stays within MAX_REPORT_JSON.
    """
    report = {k: v for k, v in report.items() if v is not None}
    body = json.dumps(report, separators=(",", ":")).encode("utf-8")
    while len(body) > MAX_REPORT_JSON and (report.get("alerts") or len(report.get("message", "")) > 80):
        if report.get("alerts"):
            report["alerts"] = report["alerts"][:-1]
        else:
            report["message"] = report["message"][:80]
        body = json.dumps(report, separators=(",", ":")).encode("utf-8")
    head = REPORT_MAGIC + struct.pack("<BBH", 1, 0, len(body)) + body
    return head + struct.pack("<I", zlib.crc32(head) & 0xFFFFFFFF)


def decode_calibrate_request(b):
    """(side, request_id) of a calibration request, or None if `b` is not a valid one."""
    if len(b) != 16 or b[:4] != CALIBRATE_MAGIC or b[4] != 1 or b[5] > 1:
        return None
    if struct.unpack_from("<I", b, 12)[0] != zlib.crc32(b[:12]) & 0xFFFFFFFF:
        return None
    return ("left", "right")[b[5]], struct.unpack_from("<I", b, 8)[0]


def calibration_progress(request_id, feedback):
    """The station's view of one SDK CalibrationFeedback dict (wuji_sdk's TypedDict)."""
    return {
        "request_id": request_id,
        "state": "running",
        "step_index": int(feedback.get("step_index", 0)),
        "step_total": int(feedback.get("step_total", 0)),
        "step_name": str(feedback.get("step_name", feedback.get("operation", ""))),
        "progress": float(feedback.get("progress", 0.0)),
        "hints": [str(h) for h in feedback.get("hints", [])][:4],
    }
