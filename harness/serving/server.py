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

A peer is untrusted (docs/trust.md): what it can cost is bounded by `Limits` (frame size, connections, handshake
and idle time, frames queued per connection), every frame is decoded by `harness.serving.wire.unpack` and its known keys
are type-checked, and a frame that breaks a rule closes that one connection with a short reason naming the rule
(code 1007). A failure inside the backbone closes the connection with its one-line summary (code 1011); the
traceback goes to the server's log, and to the peer only with `--debug`. Other connections keep their sessions.
"""

from __future__ import annotations

import asyncio
import dataclasses
import hmac
import http
import ipaddress
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.interfaces.backbone import Backbone, EpisodeContext, Observation
from harness.serving.batching import MicroBatcher
from harness.serving.wire import WireError, expect, expect_array, jsonable, pack, unpack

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

    async def answer(self, request: Any) -> dict[str, Any]:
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

    def _observation(self, request: Any) -> tuple[Observation, Any, str, EpisodeContext]:
        """The observation a request carries, every key this server knows type-checked (a `WireError` names the
        first that is not what the protocol says)."""
        expect(request, dict, "a request")
        images = {}
        for key, cam in IMAGE_KEYS.items():
            if key in request:
                image = expect_array(request[key], key, ndim=3, kinds="u")
                if image.dtype != np.uint8 or image.shape[2] != 3:
                    raise WireError(f"{key} must be uint8 HxWx3, got {image.dtype.str} {tuple(image.shape)}")
                images[cam] = np.array(image)  # writable, as in-process
        missing = [cam for cam in self.session.spec().cameras if cam not in images]
        if missing:
            raise WireError(f"{self.session.name} reads {missing}; send them under "
                            f"{[k for k, c in IMAGE_KEYS.items() if c in missing]}")
        state = request.get(STATE_KEY)
        proprio = (np.zeros(8) if state is None else
                   np.asarray(expect_array(state, STATE_KEY, ndim=1, kinds="iuf"), dtype=np.float64))
        entries = request.get(ROBOT_KEY)
        robot = {expect(k, str, f"a {ROBOT_KEY} key"): np.array(expect_array(v, f"{ROBOT_KEY}[{k}]"))
                 for k, v in ({} if entries is None else expect(entries, dict, ROBOT_KEY)).items()}
        step = expect(request.get(STEP_KEY, self.queries), int, STEP_KEY)
        obs = Observation(images=images, proprio=proprio, robot=robot, step=step)
        episode_info = request.get(EPISODE_KEY)
        if episode_info is not None:
            expect(episode_info, dict, EPISODE_KEY)
            serial = expect(episode_info.get("serial"), int, f"{EPISODE_KEY}.serial")
            instruction = expect(episode_info.get("instruction"), str, f"{EPISODE_KEY}.instruction")
            # a field the client does not send (an older client: init_token) takes its default
            fields = {f.name: expect(episode_info[f.name], CONTEXT_TYPES[f.name], f"{EPISODE_KEY}.{f.name}")
                      for f in dataclasses.fields(EpisodeContext) if f.name in episode_info}
            missing_fields = [f.name for f in dataclasses.fields(EpisodeContext)
                              if f.name not in fields and f.default is dataclasses.MISSING]
            if missing_fields:
                raise WireError(f"{EPISODE_KEY} lacks {missing_fields}")
            return obs, ("episode", serial), instruction, EpisodeContext(**fields)
        prompt = expect(request.get(PROMPT_KEY, ""), str, PROMPT_KEY)
        return obs, ("prompt", prompt), prompt, EpisodeContext(**UNKNOWN_CONTEXT)


# The type of each `EpisodeContext` field, as the wire carries it (the dataclass's annotations are strings); a field
# of another annotation is passed as it comes.
_WIRE_TYPES = {"str": str, "int": int, "float": (int, float), "bool": bool}
CONTEXT_TYPES = {f.name: _WIRE_TYPES.get(str(f.type), object) for f in dataclasses.fields(EpisodeContext)}


@dataclass(frozen=True)
class Limits:
    """What one peer can cost the server. The defaults fit the harness's own client (two 256x256 RGB frames and
    the state are ~0.4 MB a query; a worker idles while its env is built) with room to spare."""

    max_frame_mb: float = 8.0  # a larger frame is refused from its header, before it is read (close code 1009)
    max_connections: int = 64  # open websockets; one more is answered HTTP 503
    handshake_timeout_s: float = 10.0  # from TCP accept to the end of the websocket handshake
    idle_timeout_s: float = 600.0  # with no frame from the peer for this long, its connection is closed (1008)
    max_queue: int = 2  # frames read ahead per connection: memory is at most ~(max_queue + 1) x max frame each

    @property
    def max_size(self) -> int:
        return int(self.max_frame_mb * 2**20)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a name: it may resolve to any address


def bind_warning(host: str, api_key: str) -> str | None:
    """The warning for an address other machines can reach, served without an API key."""
    if api_key or is_loopback(host):
        return None
    return (f"warning: {host} is reachable from other machines and no API key is set: anyone who reaches the port "
            "can query the model (set --api-key or $RCRM_HARNESS_API_KEY)")


def authorized(headers: Any, api_key: str) -> bool:
    """Exactly one `Authorization: Api-Key KEY` header with the right key, compared in constant time."""
    given = headers.get_all("Authorization")
    if len(given) != 1:
        return False
    return hmac.compare_digest(given[0].encode("utf-8", "replace"), f"Api-Key {api_key}".encode("utf-8", "replace"))


def _reason(text: str) -> str:
    """A close reason fits in 123 bytes of UTF-8."""
    data = text.encode("utf-8")
    return text if len(data) <= 123 else data[:120].decode("utf-8", "ignore") + "..."


def _log(message: str) -> None:
    print(f"rcrm-harness serve: {message}", file=sys.stderr, flush=True)


PING_TIMEOUT_S = 300.0


async def _serve(backbone: Backbone, batcher: MicroBatcher, host: str, port: int, api_key: str, limits: Limits,
                 debug: bool, on_ready: Callable[[int], None], should_stop: Callable[[], bool]) -> None:
    from websockets.asyncio.server import serve
    from websockets.exceptions import ConnectionClosed
    from websockets.frames import CloseCode

    meta = pack(metadata(backbone, batcher))
    active: set[Any] = set()

    def check_request(connection: Any, request: Any) -> Any:
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        if api_key and not authorized(request.headers, api_key):
            return connection.respond(http.HTTPStatus.UNAUTHORIZED, "api key required\n")
        if len(active) >= limits.max_connections:
            return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE,
                                      f"over this server's limit of {limits.max_connections} connections\n")
        return None

    async def handler(ws: Any) -> None:
        if len(active) >= limits.max_connections:  # handshakes that were under way together
            await ws.close(CloseCode.TRY_AGAIN_LATER, f"over the limit of {limits.max_connections} connections")
            return
        active.add(ws)
        peer = ws.remote_address
        try:
            conn = _Connection(backbone, batcher)
            await ws.send(meta)
            while True:
                try:
                    async with asyncio.timeout(limits.idle_timeout_s):
                        frame = await ws.recv()
                except TimeoutError:
                    _log(f"{peer}: closed after {limits.idle_timeout_s:g} s without a frame")
                    await ws.close(CloseCode.POLICY_VIOLATION, f"idle for {limits.idle_timeout_s:g} s")
                    return
                try:
                    reply = pack(await conn.answer(unpack(frame)))
                except WireError as exc:
                    _log(f"{peer}: bad frame: {exc}")
                    await ws.send(f"bad frame: {exc}")
                    await ws.close(CloseCode.INVALID_DATA, _reason(f"bad frame: {exc}"))
                    return
                except Exception as exc:  # noqa: BLE001 - the backbone failed: this connection ends, the server serves on
                    summary = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"
                    _log(f"{peer}: the backbone failed:\n{traceback.format_exc()}")
                    await ws.send(traceback.format_exc() if debug else summary[:500])
                    await ws.close(CloseCode.INTERNAL_ERROR, _reason(f"internal server error: {summary}"))
                    return
                await ws.send(reply)
        except ConnectionClosed:
            return
        finally:
            active.discard(ws)

    # Keepalive pings stay on (a dead client's session is dropped), with a long timeout: a simulator's client answers
    # pings from a background thread, which gets no GIL while its process compiles a scene (tens of seconds on a
    # loaded machine), and websockets' default 20 s then closes a healthy connection.
    async with serve(handler, host, port, compression=None, max_size=limits.max_size, max_queue=limits.max_queue,
                     open_timeout=limits.handshake_timeout_s, process_request=check_request,
                     ping_interval=20, ping_timeout=PING_TIMEOUT_S) as server:
        bound = server.sockets[0].getsockname()[1]
        on_ready(int(bound))
        while not should_stop():
            await asyncio.sleep(0.5)


def run_server(backbone: Backbone, host: str, port: int, *, max_wait_s: float = 0.005, max_batch: int | None = None,
               api_key: str = "", limits: Limits = Limits(), debug: bool = False,
               on_ready: Callable[[int], None] | None = None, exit_with: int | None = None) -> None:
    """Serve `backbone` (already loaded) until interrupted, or until process `exit_with` is gone."""
    batcher = MicroBatcher(backbone, max_wait_s=max_wait_s, max_batch=max_batch)
    warning = bind_warning(host, api_key)
    if warning:
        _log(warning)

    def ready(bound: int) -> None:
        _log(f"{backbone.name} on ws://{host}:{bound} (batches of up to {batcher.limit}, wait "
             f"{batcher.max_wait_s * 1000:g} ms; frames up to {limits.max_frame_mb:g} MiB, "
             f"{limits.max_connections} connections)")
        if on_ready is not None:
            on_ready(bound)

    def should_stop() -> bool:
        return exit_with is not None and not _alive(exit_with)

    try:
        asyncio.run(_serve(backbone, batcher, host, port, api_key, limits, debug, ready, should_stop))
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
