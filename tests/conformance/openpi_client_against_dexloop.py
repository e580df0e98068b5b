"""Run openpi's reference client (openpi_client.WebsocketClientPolicy) against a dexloop policy
server for one episode and check what it gets back.

Usage: python openpi_client_against_dexloop.py <port> [--calls N] [--rl-token-dim D] [--prompt P]
Needs: pip install openpi-client typing_extensions websockets
Exits 0 when every check passed; prints what failed otherwise.
"""

import argparse
import sys
import urllib.request

import numpy as np
from openpi_client import websocket_client_policy

STATE_DIM = 54
IMAGE_KEYS = ("observation/images/head", "observation/images/wrist_left", "observation/images/wrist_right")


def check(cond, what):
    if not cond:
        raise AssertionError(what)


def observation(rng, state, prompt="pick up the cube"):
    obs = {key: rng.integers(0, 256, size=(224, 224, 3), dtype=np.uint8) for key in IMAGE_KEYS}
    obs["observation/state"] = state.astype(np.float32)
    obs["prompt"] = prompt
    return obs


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("port", type=int)
    parser.add_argument("--calls", type=int, default=10)
    parser.add_argument("--rl-token-dim", type=int, default=2048)
    parser.add_argument("--prompt", default="pick up the cube")
    args = parser.parse_args()

    with urllib.request.urlopen(f"http://127.0.0.1:{args.port}/healthz", timeout=5) as resp:
        check(resp.status == 200, f"healthz answered {resp.status}")

    policy = websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=args.port)
    meta = policy.get_server_metadata()
    check(isinstance(meta, dict), f"metadata is {type(meta)}")
    check(meta.get("action_space") in ("raw", "latent"), f"action_space {meta.get('action_space')!r}")
    if meta["action_space"] == "raw":
        check(meta.get("action_frame") in ("relative_to_q0", "absolute"), f"action_frame {meta.get('action_frame')!r}")
    horizon = meta.get("action_horizon")
    check(horizon == 32, f"action_horizon {horizon!r}")
    check(meta.get("rl_token_dim") == args.rl_token_dim, f"rl_token_dim {meta.get('rl_token_dim')!r}")
    dim = STATE_DIM if meta["action_space"] == "raw" else 32

    rng = np.random.default_rng(0)
    state = np.full(STATE_DIM, 0.05, dtype=np.float32)
    first_row = None
    for call in range(args.calls):
        out = policy.infer(observation(rng, state, args.prompt))
        actions = out["actions"]
        if first_row is None:
            first_row = np.asarray(actions)[0, :4].round(4).tolist()
        check(isinstance(actions, np.ndarray), f"call {call}: actions is {type(actions)}")
        check(actions.shape == (horizon, dim), f"call {call}: actions shape {actions.shape}")
        check(actions.dtype in (np.float32, np.float64), f"call {call}: actions dtype {actions.dtype}")
        check(np.isfinite(actions).all(), f"call {call}: non-finite actions")
        token = out.get("rl_token")
        check(isinstance(token, np.ndarray) and token.shape == (args.rl_token_dim,), f"call {call}: rl_token {getattr(token, 'shape', token)}")
        check(np.isfinite(token).all(), f"call {call}: non-finite rl_token")
        check("infer_ms" in out["policy_timing"], f"call {call}: policy_timing {out['policy_timing']}")
        timing = out["server_timing"]
        check("infer_ms" in timing, f"call {call}: server_timing {timing}")
        check(("prev_total_ms" in timing) == (call > 0), f"call {call}: prev_total_ms presence {timing}")
        if meta["action_space"] == "raw" and meta["action_frame"] == "relative_to_q0":
            # Execute 25 frames of the chunk, as the station would: q = q0 + a_25.
            state = (state + actions[24]).astype(np.float32)

    # A bad observation must come back as openpi's error: traceback text, then close 1011.
    try:
        policy.infer({"prompt": "no state"})
    except RuntimeError as e:
        check("Traceback" in str(e) and "observation/state" in str(e), f"error text: {e}")
    else:
        raise AssertionError("an observation without state did not raise")

    print(f"openpi_client against dexloop: {args.calls} infer calls ok, metadata {meta}")
    print(f"first actions row {first_row}")


if __name__ == "__main__":
    try:
        main()
    except AssertionError as e:
        print(f"conformance check failed: {e}", file=sys.stderr)
        sys.exit(1)
