"""Python reference numbers for benches/policy_codec.rs, on the same payload: openpi-client's
msgpack_numpy.packb of one observation (3 cameras 224x224x3 uint8, float32[54] state, prompt) and
unpackb of one result (float32 32x54 actions, float32[2048] rl_token, timing maps), plus the
loopback round trip of WebsocketClientPolicy.infer against a trivial policy.

Usage: python bench_openpi_pack.py [--iters N] [--port P]
Without --port the round trip runs against an in-process openpi-style server with a trivial
policy (see openpi_style_server.py); with --port, against whatever serves 127.0.0.1:P.
"""

import argparse
import asyncio
import os
import sys
import threading
import time

import numpy as np
from openpi_client import msgpack_numpy
from openpi_client import websocket_client_policy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import openpi_style_server  # noqa: E402

KEYS = ("observation/images/head", "observation/images/wrist_left", "observation/images/wrist_right")


def payloads():
    images = {}
    for c, key in enumerate(KEYS):
        i = np.arange(224 * 224 * 3, dtype=np.int64)
        images[key] = ((i * 7 + c * 31) % 251).astype(np.uint8).reshape(224, 224, 3)
    obs = dict(images)
    obs["observation/state"] = (0.01 * np.arange(54)).astype(np.float32)
    obs["prompt"] = "pick up the red cube and place it in the bowl"
    t = np.arange(32)[:, None]
    j = np.arange(54)[None, :]
    result = {
        "actions": (1e-3 * t * j).astype(np.float32),
        "rl_token": np.sin(0.01 * np.arange(2048)).astype(np.float32),
        "policy_timing": {"infer_ms": 12.5},
        "server_timing": {"infer_ms": 13.0, "prev_total_ms": 20.0},
    }
    return obs, result


def per_call_us(fn, iters):
    for _ in range(min(50, iters)):
        fn()
    best = float("inf")
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(iters):
            fn()
        best = min(best, (time.perf_counter() - start) / iters)
    return best * 1e6


class TrivialPolicy:
    def infer(self, obs):
        return {"actions": np.zeros((32, 54), dtype=np.float32), "policy_timing": {"infer_ms": 0.0}}


def start_trivial_server():
    ready = threading.Event()
    box = {}

    async def run():
        import websockets.asyncio.server as ws_server

        async with ws_server.serve(
            lambda ws: openpi_style_server.handler(ws, TrivialPolicy(), {}),
            "127.0.0.1",
            0,
            compression=None,
            max_size=None,
        ) as server:
            box["port"] = next(iter(server.sockets)).getsockname()[1]
            ready.set()
            await asyncio.Future()

    threading.Thread(target=lambda: asyncio.run(run()), daemon=True).start()
    if not ready.wait(30):
        raise RuntimeError("trivial server did not start")
    return box["port"]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--iters", type=int, default=1000)
    parser.add_argument("--port", type=int)
    args = parser.parse_args()

    obs, result = payloads()
    obs_bytes = msgpack_numpy.packb(obs)
    result_bytes = msgpack_numpy.packb(result)
    pack = per_call_us(lambda: msgpack_numpy.packb(obs), args.iters)
    unpack = per_call_us(lambda: msgpack_numpy.unpackb(result_bytes), args.iters)
    both = per_call_us(lambda: (msgpack_numpy.packb(obs), msgpack_numpy.unpackb(result_bytes)), args.iters)
    server_unpack = per_call_us(lambda: msgpack_numpy.unpackb(obs_bytes), args.iters)
    print(f"observation {len(obs_bytes)} bytes, result {len(result_bytes)} bytes")
    print(f"packb(observation):            {pack:8.1f} us")
    print(f"unpackb(result):               {unpack:8.1f} us")
    print(f"per request (packb + unpackb): {both:8.1f} us")
    print(f"server-side unpackb(obs):      {server_unpack:8.1f} us")

    port = args.port if args.port is not None else start_trivial_server()
    client = websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=port)
    rtt = per_call_us(lambda: client.infer(obs), max(50, args.iters // 5))
    target = f"127.0.0.1:{port}" if args.port is not None else "in-process python server, trivial policy"
    print(f"loopback round trip ({target}): {rtt / 1000:8.3f} ms")


if __name__ == "__main__":
    main()
