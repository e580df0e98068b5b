"""A small policy server that behaves like openpi's WebsocketPolicyServer, built on
openpi_client.msgpack_numpy and websockets: metadata frame first, then lock-step infer; an
exception is sent as a traceback text frame and the connection closed with 1011; GET /healthz
answers 200. It returns H x 54 relative joint actions (and an rl_token), for testing dexloop's
client against the reference encoding.

Usage: python openpi_style_server.py <port> [--empty-metadata] [--max-seconds S]
Port 0 picks a free port; the server prints "PORT <n>" once it listens.
A prompt of "raise" makes the policy raise ValueError("requested failure").
"""

import argparse
import asyncio
import http
import sys
import time
import traceback

import numpy as np
from openpi_client import msgpack_numpy
import websockets.asyncio.server as ws_server
import websockets.frames

HORIZON = 32
STATE_DIM = 54


class RampPolicy:
    """Relative actions that ramp every joint by 1 mrad per frame, plus a state-derived token."""

    def infer(self, obs):
        state = np.asarray(obs["observation/state"])
        if state.shape != (STATE_DIM,):
            raise ValueError(f"state has shape {state.shape}, expected ({STATE_DIM},)")
        if obs.get("prompt") == "raise":
            raise ValueError("requested failure")
        start = time.monotonic()
        steps = np.arange(1, HORIZON + 1, dtype=np.float32)[:, None]
        actions = np.broadcast_to(steps * 1e-3, (HORIZON, STATE_DIM)).astype(np.float32)
        token = np.tanh(np.resize(state.astype(np.float32), 2048))
        return {
            "actions": actions,
            "rl_token": token,
            "policy_timing": {"infer_ms": (time.monotonic() - start) * 1000},
        }


def health_check(connection, request):
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


async def handler(websocket, policy, metadata):
    packer = msgpack_numpy.Packer()
    await websocket.send(packer.pack(metadata))
    prev_total_time = None
    while True:
        try:
            start_time = time.monotonic()
            obs = msgpack_numpy.unpackb(await websocket.recv())
            infer_time = time.monotonic()
            action = policy.infer(obs)
            infer_time = time.monotonic() - infer_time
            action["server_timing"] = {"infer_ms": infer_time * 1000}
            if prev_total_time is not None:
                action["server_timing"]["prev_total_ms"] = prev_total_time * 1000
            await websocket.send(packer.pack(action))
            prev_total_time = time.monotonic() - start_time
        except websockets.ConnectionClosed:
            break
        except Exception:
            await websocket.send(traceback.format_exc())
            await websocket.close(
                code=websockets.frames.CloseCode.INTERNAL_ERROR,
                reason="Internal server error. Traceback included in previous frame.",
            )
            break


async def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("port", type=int)
    parser.add_argument("--empty-metadata", action="store_true", help="send {} like a stock openpi server")
    parser.add_argument("--max-seconds", type=float, default=120.0, help="exit after this long")
    args = parser.parse_args()

    metadata = {} if args.empty_metadata else {
        "action_space": "raw",
        "action_frame": "relative_to_q0",
        "action_horizon": HORIZON,
        "rl_token_dim": 2048,
        "server": "openpi_style_server.py",
    }
    policy = RampPolicy()
    async with ws_server.serve(
        lambda ws: handler(ws, policy, metadata),
        "127.0.0.1",
        args.port,
        compression=None,
        max_size=None,
        process_request=health_check,
    ) as server:
        port = next(iter(server.sockets)).getsockname()[1]
        print(f"PORT {port}", flush=True)
        await asyncio.sleep(args.max_seconds)


if __name__ == "__main__":
    asyncio.run(main())
    sys.exit(0)
