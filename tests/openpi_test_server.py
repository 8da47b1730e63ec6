"""A policy server that knows only OpenPI's plain protocol, built from `websockets` and OpenPI's own
`openpi_client.msgpack_numpy` (not the harness's codec), recording what it receives.

    python -m tests.openpi_test_server --port 0 --ready-file F --log L.jsonl --dump D.npz [--kill-at N]

It sends metadata on connect, then answers each observation map with a 10-step `actions` chunk that is a function
of the received state (so a test can recompute what was executed) and `server_timing`, as OpenPI's server does.
Every request is logged (keys, dtypes, shapes, the actions sent); the arrays of the first request are dumped.
`--kill-at N` SIGKILLs this process on receiving its N-th request (a server dying mid-episode).
Bound to 127.0.0.1; it ends by itself after `--lifetime` seconds.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
from pathlib import Path

import numpy as np
from openpi_client import msgpack_numpy
from websockets.asyncio.server import serve

METADATA = {"policy": "openpi-test-server", "action_horizon": 10, "note": np.arange(3)}
HORIZON = 10


def actions_for(state: np.ndarray) -> np.ndarray:
    """Small moves that depend on the state; step t of the chunk differs from step t+1."""
    base = np.r_[0.2 * np.tanh(np.asarray(state[:6], dtype=np.float64)), -1.0]
    return np.stack([base * (1.0 - 0.05 * t) for t in range(HORIZON)])


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--ready-file", required=True)
    p.add_argument("--log", required=True)
    p.add_argument("--dump", required=True)
    p.add_argument("--kill-at", type=int, default=0)
    p.add_argument("--lifetime", type=float, default=300.0)
    args = p.parse_args()
    count = 0

    async def handler(ws) -> None:
        nonlocal count
        packer = msgpack_numpy.Packer()
        await ws.send(packer.pack(METADATA))
        async for frame in ws:
            count += 1
            if count == args.kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            obs = msgpack_numpy.unpackb(frame)
            actions = actions_for(obs["observation/state"])
            entry = {k: ({"dtype": v.dtype.str, "shape": list(v.shape)} if isinstance(v, np.ndarray)
                         else {"type": type(v).__name__, "value": v}) for k, v in obs.items()}
            entry["_actions"] = actions.tolist()
            with open(args.log, "a") as f:
                f.write(json.dumps(entry) + "\n")
            if not Path(args.dump).exists():
                np.savez(args.dump, **{k.replace("/", "__"): v for k, v in obs.items()})
            await ws.send(packer.pack({"actions": actions, "server_timing": {"infer_ms": 1.5}}))

    async def run() -> None:
        async with serve(handler, "127.0.0.1", args.port, compression=None, max_size=None) as server:
            port = server.sockets[0].getsockname()[1]
            tmp = Path(args.ready_file + ".tmp")
            tmp.write_text(str(port))
            os.replace(tmp, args.ready_file)
            await asyncio.sleep(args.lifetime)

    asyncio.run(run())


if __name__ == "__main__":
    main()
