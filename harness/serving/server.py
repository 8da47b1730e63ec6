"""A harness backbone behind OpenPI's websocket protocol (`rcrm-harness serve`).

Any client that speaks the plain protocol (OpenPI's `WebsocketClientPolicy`, its LIBERO example) gets the metadata
on connect and an `actions` chunk per observation map (`observation/image`, `observation/wrist_image`,
`observation/state`, `prompt`), with `server_timing`. The harness's own client (`--backbone openpi`, and the
workers of `run --workers N` with a shared model) reads `rcrm_harness` in the metadata and then sends what the
served backbone reads in-process: frames at the env's resolution, the proprio, the robot entries, and under
`rcrm/episode` the episode's instruction and context (so the served backbone's `reset` gets exactly what it gets
in-process, and its per-episode state follows the client's episodes). A plain client cannot say when an episode
starts: its session is reset at connection and whenever its prompt changes.

Each connection has its own session (`Backbone.session()`: shared weights, own episode state, e.g. LeRobot's action
queues); every call into the model runs on one thread through `harness.serving.batching.MicroBatcher`, which answers
queries that arrive together in one forward pass when the backbone declares `max_batch > 1` and `--max-batch`
asks for it (opt-in: see `harness.serving.batching`).
"""

from __future__ import annotations

import asyncio
import dataclasses
import http
import os
import sys
import time
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

from harness.interfaces.backbone import Backbone, EpisodeContext, Observation
from harness.serving.batching import MicroBatcher
from harness.serving.wire import jsonable, pack, unpack

PROTOCOL_VERSION = 1
META_KEY = "rcrm_harness"
IMAGE_KEYS = {"observation/image": "agentview", "observation/wrist_image": "robot0_eye_in_hand"}
STATE_KEY = "observation/state"
PROMPT_KEY = "prompt"
EPISODE_KEY = "rcrm/episode"  # {"serial", "instruction", and every EpisodeContext field}
STEP_KEY = "rcrm/step"
ROBOT_KEY = "rcrm/robot"
UNKNOWN_CONTEXT = dict(suite="", task_id=-1, task_name="", init_index=-1, seed=0, arm="unguarded", max_steps=0)


def metadata(backbone: Backbone, batcher: MicroBatcher) -> dict[str, Any]:
    spec = backbone.spec()
    return {
        META_KEY: {
            "protocol": PROTOCOL_VERSION,
            "backbone": backbone.name,
            "backbone_version": backbone.version,
            "spec": {"chunk_size": spec.chunk_size, "cameras": list(spec.cameras), "privileged": spec.privileged,
                     "proprio": spec.proprio},
            # a re-query of a sampling backbone is a fresh sample: the client must call, not answer from its cache
            "stochastic": bool(getattr(backbone, "stochastic", False)),
            "max_batch": batcher.limit,
            "max_wait_ms": round(batcher.max_wait_s * 1000, 3),
            "describe": jsonable(backbone.describe()),
        }
    }


class _Connection:
    """One client: its session of the backbone and where its episode stands."""

    def __init__(self, backbone: Backbone, batcher: MicroBatcher) -> None:
        self.session = backbone.session()
        self.batcher = batcher
        self.episode: Any = None  # the harness client's episode serial, or a plain client's prompt
        self.queries = 0

    async def answer(self, request: dict[str, Any]) -> dict[str, Any]:
        received = time.perf_counter()
        obs, episode, instruction, context = self._observation(request)
        if episode != self.episode:
            await asyncio.wrap_future(self.batcher.call(self.session, lambda: self.session.reset(instruction, context)))
            self.episode = episode
        answer = await asyncio.wrap_future(self.batcher.query(self.session, obs))
        self.queries += 1
        return {
            "actions": np.ascontiguousarray(answer.chunk, dtype=np.float64),
            "server_timing": {
                "infer_ms": answer.infer_s * 1000,
                "queue_ms": answer.wait_s * 1000,
                "total_ms": (time.perf_counter() - received) * 1000,
                "batch_size": answer.batch_size,
            },
        }

    def _observation(self, request: dict[str, Any]) -> tuple[Observation, Any, str, EpisodeContext]:
        if not isinstance(request, dict):
            raise ValueError(f"expected an observation map, got {type(request).__name__}")
        images = {cam: np.array(request[key]) for key, cam in IMAGE_KEYS.items() if key in request}  # writable, as in-process
        missing = [cam for cam in self.session.spec().cameras if cam not in images]
        if missing:
            raise ValueError(f"{self.session.name} reads {missing}; send them under "
                             f"{[k for k, c in IMAGE_KEYS.items() if c in missing]}")
        proprio = np.asarray(request.get(STATE_KEY, np.zeros(8)), dtype=np.float64)
        robot = {k: np.asarray(v) for k, v in (request.get(ROBOT_KEY) or {}).items()}
        step = int(request.get(STEP_KEY, self.queries))
        obs = Observation(images=images, proprio=proprio, robot=robot, step=step)
        episode_info = request.get(EPISODE_KEY)
        if isinstance(episode_info, dict):
            # a field the client does not send (an older client: init_token) takes its default
            fields = {f.name: episode_info[f.name] for f in dataclasses.fields(EpisodeContext) if f.name in episode_info}
            return obs, ("episode", episode_info["serial"]), str(episode_info["instruction"]), EpisodeContext(**fields)
        prompt = str(request.get(PROMPT_KEY, ""))
        return obs, ("prompt", prompt), prompt, EpisodeContext(**UNKNOWN_CONTEXT)


PING_TIMEOUT_S = 300.0


async def _serve(backbone: Backbone, batcher: MicroBatcher, host: str, port: int, api_key: str,
                 on_ready: Callable[[int], None], should_stop: Callable[[], bool]) -> None:
    from websockets.asyncio.server import serve
    from websockets.exceptions import ConnectionClosed
    from websockets.frames import CloseCode

    meta = pack(metadata(backbone, batcher))

    def check_request(connection: Any, request: Any) -> Any:
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        if api_key and request.headers.get("Authorization") != f"Api-Key {api_key}":
            return connection.respond(http.HTTPStatus.UNAUTHORIZED, "api key required\n")
        return None

    async def handler(ws: Any) -> None:
        conn = _Connection(backbone, batcher)
        await ws.send(meta)
        try:
            async for frame in ws:
                try:
                    reply = pack(await conn.answer(unpack(frame)))
                except Exception:  # noqa: BLE001 - the client gets the traceback as OpenPI's server sends it
                    await ws.send(traceback.format_exc())
                    await ws.close(CloseCode.INTERNAL_ERROR, "internal server error; traceback in the previous frame")
                    return
                await ws.send(reply)
        except ConnectionClosed:
            return

    # Keepalive pings stay on (a dead client's session is dropped), with a long timeout: a simulator's client answers
    # pings from a background thread, which gets no GIL while its process compiles a scene (tens of seconds on a
    # loaded machine), and websockets' default 20 s then closes a healthy connection.
    async with serve(handler, host, port, compression=None, max_size=None, process_request=check_request,
                     ping_interval=20, ping_timeout=PING_TIMEOUT_S) as server:
        bound = server.sockets[0].getsockname()[1]
        on_ready(int(bound))
        while not should_stop():
            await asyncio.sleep(0.5)


def run_server(backbone: Backbone, host: str, port: int, *, max_wait_s: float = 0.005, max_batch: int | None = None,
               api_key: str = "", on_ready: Callable[[int], None] | None = None,
               exit_with: int | None = None) -> None:
    """Serve `backbone` (already loaded) until interrupted, or until process `exit_with` is gone."""
    batcher = MicroBatcher(backbone, max_wait_s=max_wait_s, max_batch=max_batch)

    def ready(bound: int) -> None:
        print(f"rcrm-harness serve: {backbone.name} on ws://{host}:{bound} (batches of up to {batcher.limit}, "
              f"wait {batcher.max_wait_s * 1000:g} ms)", file=sys.stderr, flush=True)
        if on_ready is not None:
            on_ready(bound)

    def should_stop() -> bool:
        return exit_with is not None and not _alive(exit_with)

    try:
        asyncio.run(_serve(backbone, batcher, host, port, api_key, ready, should_stop))
    finally:
        batcher.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
