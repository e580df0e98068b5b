#!/usr/bin/env python3
"""A robot-bridge endpoint for Wuji Hands (devices/PROTOCOLS.md, "Robot bridge (UDP)").

The station (`[robot] kind = "bridge"`, `addr = "127.0.0.1:9870"`) talks to this adapter as to any
endpoint. The hand blocks of each command (left hand q[14:34], right hand q[34:54], Wuji joint
order, radians) go to two Wuji Hands through Wuji's official `wujihandpy` (position targets through
its real-time controller); their measured positions come back as the hand blocks of the state.
The arm blocks are the arm vendor's: every command datagram is relayed unchanged to the arm
endpoint (`--arms host:port`, which speaks the same protocol, e.g. `dexloop sim-robot`), and the
arm blocks, e-stop and faults of its state are passed back.

Safety, as the protocol asks of an endpoint:
- command watchdog: no command for --command-timeout-s (0.25 s) and the hands are held where they
  are (targets = measured), the `holding` flag set, until the next command;
- a hand that is absent or has dropped out, and an arm endpoint that is silent, is reported in the
  state's fault text and as the robot's e-stop, so the station holds the whole robot until it is
  back and the operator releases the e-stop: nothing moves with a hand the station cannot see;
- joint error codes and over-temperature (--max-temperature-c, 70) are faults and e-stops too, and
  the hand is held.

About once a second each hand is reported to the station as a device report (devices/PROTOCOLS.md,
"Device reports"): connected, absent or faulty in the SDK's words, its firmware version, and its
joint error codes and temperatures as alerts; `dexloop devices check` and the console show them.

Run it on the host the hands are plugged into (USB). A loopback station link needs no key; off
loopback give --auth-key (the rig's robot.auth_key): commands are then opened and states and
reports sealed with it. --arms-auth-key keys the link to the arm endpoint the same way (commands
are re-sealed for it, its states opened). Without hands it reports them absent in the SDK's own
words and keeps trying.

    python3 devices/bridges/wuji_hand_endpoint.py --bind 127.0.0.1:9870 --arms 127.0.0.1:9880
"""

import argparse
import socket
import struct
import sys
import threading
import time
import zlib

from dexloop_link import Link, LinkRefused, encode_report

JOINT_DIM = 54
HAND_BLOCK = {"left": (14, 34), "right": (34, 54)}
COMMAND_LEN = 456
FLAG_NO_COMMAND = 2
FLAG_ESTOP, FLAG_HOLDING = 1, 2
REPORT_PERIOD_S = 1.0


def parse_command(b):
    """(sequence, flags, q) of a command datagram, or None if it is not one."""
    if len(b) != COMMAND_LEN or b[:4] != b"DXRC" or b[4] != 1:
        return None
    if struct.unpack_from("<I", b, 452)[0] != zlib.crc32(b[:452]) & 0xFFFFFFFF:
        return None
    flags = b[5]
    sequence = struct.unpack_from("<I", b, 8)[0]
    q = list(struct.unpack_from(f"<{JOINT_DIM}d", b, 20))
    if any(v != v or v in (float("inf"), float("-inf")) for v in q):
        return None
    return sequence, flags, q


def parse_state(b):
    """(flags, fault, q) of a state datagram, or None if it is not one."""
    if len(b) < 460 or b[:4] != b"DXRS" or b[4] != 1:
        return None
    flags, fault_len = b[5], struct.unpack_from("<H", b, 6)[0]
    if len(b) != 460 + fault_len:
        return None
    if struct.unpack_from("<I", b, 456 + fault_len)[0] != zlib.crc32(b[: 456 + fault_len]) & 0xFFFFFFFF:
        return None
    q = list(struct.unpack_from(f"<{JOINT_DIM}d", b, 24))
    return flags, b[456 : 456 + fault_len].decode("utf-8", "replace"), q


def encode_state(sequence, command_seq, flags, q, fault):
    fault_bytes = fault.encode("utf-8")[:4000]
    head = b"DXRS" + struct.pack("<BBHIIQ", 1, flags, len(fault_bytes), sequence & 0xFFFFFFFF, command_seq & 0xFFFFFFFF, time.monotonic_ns())
    body = head + struct.pack(f"<{JOINT_DIM}d", *q) + fault_bytes
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def five_by_four(q20):
    """The 20 joints of a hand block as wujihandpy's 5 fingers x 4 joints (firmware order)."""
    return [list(q20[4 * f : 4 * f + 4]) for f in range(5)]


def hand_block(array):
    """wujihandpy's 5 x 4 positions back to the 20 joints of a hand block."""
    return [float(v) for finger in array for v in finger]


class WujiHandLink:
    """One hand through wujihandpy: connect (and reconnect), targets in, positions out, faults."""

    def __init__(self, side, args):
        self.side, self.args = side, args
        self.fault = f"{side} hand: not connected yet"
        self.report = {"device": "wuji_hand", "side": side, "state": "absent", "message": "not connected yet", "alerts": []}
        self.positions = None  # the last measured 20 joints
        self.target = None
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def set_target(self, q20):
        with self.lock:
            self.target = q20

    def snapshot(self):
        with self.lock:
            return self.positions, self.fault

    def device_report(self):
        with self.lock:
            return dict(self.report)

    def set_report(self, **fields):
        with self.lock:
            self.report.update(fields)

    def run(self):
        try:
            import wujihandpy
        except ImportError:
            with self.lock:
                self.fault = f"{self.side} hand: wujihandpy is missing (pip install wujihandpy)"
            self.set_report(state="absent", message="wujihandpy is missing (pip install wujihandpy)")
            return
        while not self.stop.is_set():
            try:
                hand = wujihandpy.Hand(side=self.side)
            except Exception as e:  # the SDK's ConnectionError and friends; none may stop the adapter
                with self.lock:
                    self.fault, self.positions = f"{self.side} hand: absent: {e}", None
                self.set_report(state="absent", message=str(e), firmware=None, alerts=[])
                print(f"{self.side} hand: absent: {e}", file=sys.stderr, flush=True)
                self.stop.wait(self.args.retry_s)
                continue
            try:
                self.drive(wujihandpy, hand)
            except Exception as e:
                with self.lock:
                    self.fault, self.positions = f"{self.side} hand: lost: {e}", None
                self.set_report(state="absent", message=f"lost: {e}")
                print(f"{self.side} hand: lost: {e}", file=sys.stderr, flush=True)
                self.stop.wait(self.args.retry_s)

    def drive(self, wujihandpy, hand):
        try:
            firmware = f"0x{int(hand.read_firmware_version()):08x}"
        except Exception:
            firmware = None
        self.set_report(state="connected", message=None, firmware=firmware, alerts=[])
        hand.write_joint_enabled(True)
        last_check, check_fault = 0.0, ""
        with hand.realtime_controller(enable_upstream=True, filter=wujihandpy.filter.LowPass(cutoff_freq=10.0)) as ctl:
            while not self.stop.is_set():
                measured = hand_block(ctl.get_joint_actual_position())
                if time.monotonic() - last_check > 1.0:
                    last_check = time.monotonic()
                    errors = [int(c) for finger in hand.read_joint_error_code() for c in finger]
                    temperatures = [float(t) for finger in hand.read_joint_temperature() for t in finger]
                    bad = [f"joint {j} error 0x{c:04x}" for j, c in enumerate(errors) if c]
                    bad += [f"joint {j} at {t:.0f} C" for j, t in enumerate(temperatures) if t > self.args.max_temperature_c]
                    check_fault = f"{self.side} hand: " + ", ".join(bad) if bad else ""
                    hottest = max(temperatures) if temperatures else None
                    self.set_report(
                        state="fault" if bad else "connected",
                        message=f"hottest joint {hottest:.0f} C" if hottest is not None else None,
                        alerts=bad,
                    )
                with self.lock:
                    self.positions, self.fault = measured, check_fault
                    target = None if check_fault else self.target
                # Held (no target, a fault, the watchdog): stay where the hand is.
                ctl.set_joint_target_position(five_by_four(target if target is not None else measured))
                time.sleep(1.0 / self.args.state_hz)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bind", default="127.0.0.1:9870", help="where the station's commands arrive")
    parser.add_argument("--arms", required=True, help="the arm vendor's endpoint (same protocol), host:port")
    parser.add_argument("--sides", nargs="+", default=["left", "right"], choices=["left", "right"])
    parser.add_argument("--command-timeout-s", type=float, default=0.25)
    parser.add_argument("--arms-timeout-s", type=float, default=0.2, help="an arm endpoint silent this long is a fault")
    parser.add_argument("--state-hz", type=float, default=100.0)
    parser.add_argument("--retry-s", type=float, default=1.0, help="seconds between tries to reach an absent hand")
    parser.add_argument("--max-temperature-c", type=float, default=70.0)
    parser.add_argument("--seconds", type=float, default=None, help="stop after this long (default: run until killed)")
    parser.add_argument("--auth-key", help="the station link's key file (the rig's robot.auth_key)")
    parser.add_argument("--arms-auth-key", help="the arm endpoint link's key file")
    args = parser.parse_args()
    try:
        station_link, arms_link = Link(args.auth_key), Link(args.arms_auth_key)
    except (OSError, ValueError) as e:
        print(f"wuji_hand_endpoint.py: {e}", file=sys.stderr)
        return 2

    host, port = args.bind.rsplit(":", 1)
    station = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    station.bind((host, int(port)))
    station.settimeout(0.002)
    ahost, aport = args.arms.rsplit(":", 1)
    arms_addr = (ahost, int(aport))
    arms = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    arms.bind(("127.0.0.1" if ahost in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
    arms.settimeout(0.0)
    print(f"wuji hand endpoint on {station.getsockname()[0]}:{station.getsockname()[1]}, arms at {args.arms}", file=sys.stderr, flush=True)

    hands = {side: WujiHandLink(side, args) for side in args.sides}
    peer, command_seq, last_command_t, state_seq = None, 0, None, 0
    commanded = [0.0] * JOINT_DIM
    arm_q, arm_flags, arm_fault, arm_t = None, 0, "", None
    started, next_state, next_report = time.monotonic(), time.monotonic(), time.monotonic()
    while args.seconds is None or time.monotonic() - started < args.seconds:
        try:
            data, addr = station.recvfrom(2048)
            try:
                data = station_link.open(data)
            except LinkRefused as e:
                print(f"command refused from {addr[0]}:{addr[1]}: {e}", file=sys.stderr, flush=True)
                data = b""
            parsed = parse_command(data)
            if parsed is not None:
                peer, (command_seq, flags, q) = addr, parsed
                last_command_t = time.monotonic()
                arms.sendto(arms_link.seal(data), arms_addr)  # the arm vendor's endpoint gets the station's command as it is
                if not flags & FLAG_NO_COMMAND:
                    commanded = q
                    for side, link in hands.items():
                        lo, hi = HAND_BLOCK[side]
                        link.set_target(q[lo:hi])
        except socket.timeout:
            pass
        while True:
            try:
                state = parse_state(arms_link.open(arms.recv(8192)))
            except (BlockingIOError, socket.timeout):
                break
            except LinkRefused as e:
                print(f"arm state refused: {e}", file=sys.stderr, flush=True)
                continue
            if state is not None:
                arm_flags, arm_fault, arm_q = state
                arm_t = time.monotonic()
        now = time.monotonic()
        holding = last_command_t is None or now - last_command_t > args.command_timeout_s
        if holding:
            for link in hands.values():
                link.set_target(None)
        if peer is None or now < next_state:
            continue
        next_state = now + 1.0 / args.state_hz
        faults = []
        q = list(arm_q) if arm_q is not None else list(commanded)
        if arm_t is None or now - arm_t > args.arms_timeout_s:
            faults.append(f"arm endpoint {args.arms}: no state")
        elif arm_fault:
            faults.append(arm_fault)
        for side, link in hands.items():
            positions, fault = link.snapshot()
            lo, hi = HAND_BLOCK[side]
            if positions is not None:
                q[lo:hi] = positions
            if fault or positions is None:
                faults.append(fault or f"{side} hand: no measurement")
        flags = (FLAG_ESTOP if faults or arm_flags & FLAG_ESTOP else 0) | (FLAG_HOLDING if holding else 0)
        station.sendto(station_link.seal(encode_state(state_seq, command_seq, flags, q, "; ".join(faults))), peer)
        state_seq += 1
        if now >= next_report:
            next_report = now + REPORT_PERIOD_S
            for link in hands.values():
                station.sendto(station_link.seal(encode_report(link.device_report())), peer)
    for link in hands.values():
        link.stop.set()
    print("wuji hand endpoint stopped", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
