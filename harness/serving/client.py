"""The client side of serving: a backbone that is a policy served over OpenPI's websocket protocol (OpenPI's
`serve_policy.py`, or `rcrm-harness serve`). The built-in `openpi` backbone (`plugins/openpi.py`) is this client
under its plugin name; a run's shared model (`harness.pipeline.shared_model`) hands its workers one too.

Against an OpenPI server each query sends exactly what OpenPI's LIBERO client (`examples/libero/main.py`) sends:

    observation/image        agentview, rotated 180 degrees, resize_with_pad to `resize` (224), uint8
    observation/wrist_image  robot0_eye_in_hand, the same
    observation/state        eef position (3), axis-angle of the eef quaternion (3), gripper qpos (2): float64
    prompt                   the instruction

and executes the first `chunk_size` (OpenPI's `replan_steps`, 5; `replan_steps=K` is still accepted) of the
`actions` it gets back (fewer is an error, as OpenPI's client asserts). Against `rcrm-harness serve` (its metadata says `rcrm_harness`), the client sends what the served backbone
reads in-process (frames at the env's resolution, the robot entries, the episode's context) and executes its chunk
whole, so that records equal an in-process run's.

The connection is opened in `load()` (waiting up to `wait_s` for the server), its metadata goes into the manifest;
each record's `backbone_report` holds every query's round-trip time and the server's own timing when it sends one.
A connection lost during an episode fails that episode (phase `query`, the reason in the message); the next
episode reconnects.

A server is untrusted like any peer (docs/trust.md): its frames are decoded by `harness.serving.wire.unpack`, a frame over
`max_frame_mb` is refused from its header, the metadata's `rcrm_harness` entry and every reply are type-checked,
and a reply that is not a finite k x 7 chunk fails the episode with `BadServerReply` naming the server (the
connection is dropped; the next episode reconnects). It never costs more than that episode.
"""

from __future__ import annotations

import inspect
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.interfaces.backbone import ACTION_DIM, CAMERAS, Backbone, BackboneSpec, EpisodeContext, Observation, chunk_size_param
from harness.errors import UsageError
from harness.interfaces.params import param
from harness.serving.server import EPISODE_KEY, IMAGE_KEYS, META_KEY, PROMPT_KEY, ROBOT_KEY, STATE_KEY, STEP_KEY

INSTALL_HINT = "pip install 'rcrm-harness[openpi]'"
API_KEY_VARIABLE = "RCRM_HARNESS_API_KEY"  # `serve --api-key` reads the same variable
ROBOT_ENTRIES = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos")


@dataclass(frozen=True)
class OpenPIParams:
    host: str = param("127.0.0.1", help="server host, or a ws:// / wss:// URI")
    port: int = param(8000, lo=0, hi=65535, help="server port (0: none, the host URI says it)")
    api_key: str = param("", help="sent as `Authorization: Api-Key KEY`, as OpenPI's client does (default: "
                         "$RCRM_HARNESS_API_KEY; options are written to the manifest, the environment is not)")
    chunk_size: int = chunk_size_param(5, hi=10_000, aliases=("replan_steps",),
                                       help="actions executed per query (OpenPI's LIBERO client's replan_steps: 5); "
                                       "an rcrm-harness server's chunk runs whole")
    resize: int = param(224, lo=0, hi=4096, help="resize_with_pad size of both cameras (OpenPI: 224; 0 = as rendered); "
                        "an rcrm-harness server gets frames as rendered")
    wait_s: float = param(0.0, lo=0.0, hi=86_400.0, help="how long to wait for the server to accept a connection")
    max_frame_mb: float = param(8.0, lo=0.01, hi=4096.0, help="largest frame taken from the server, in MiB (a reply "
                                "is a few KB); a larger one fails the episode before it is read")
    as_served: bool = param(False, help="records name the served backbone (set by run's own shared model)")


class ServerUnreachable(ConnectionError):
    """No server accepted a connection within `wait_s`."""


class ServerConnectionLost(ConnectionError):
    """The connection broke during a query."""


class BadServerReply(RuntimeError):
    """The server sent what the protocol does not allow: a malformed or oversized frame, metadata of the wrong
    shape, a reply that is not a finite k x 7 chunk. The message names the server and the broken rule."""


def frame_too_big(exc: Exception) -> bool:
    """Whether this end closed the connection because a frame was over its `max_size` (code 1009)."""
    from websockets.frames import CloseCode

    sent = getattr(exc, "sent", None)
    return sent is not None and sent.code == CloseCode.MESSAGE_TOO_BIG


def read_metadata(frame: Any, uri: str) -> dict[str, Any]:
    """The server's metadata frame decoded, with the harness server's `rcrm_harness` entry type-checked (the client
    builds its spec from it); a plain OpenPI server's metadata goes to the manifest as it is."""
    from harness.serving.wire import WireError, expect, unpack

    try:
        meta = unpack(frame)
        if not isinstance(meta, dict):
            return {"metadata": meta}
        if META_KEY not in meta:
            return meta
        served = expect(meta[META_KEY], dict, META_KEY)
        spec = expect(served.get("spec"), dict, f"{META_KEY}.spec")
        for key, types in (("protocol", int), ("backbone", str), ("backbone_version", str)):
            expect(served.get(key), types, f"{META_KEY}.{key}")
        for key, types in (("stochastic", bool), ("max_batch", int), ("describe", dict)):  # read with defaults
            if key in served:
                expect(served[key], types, f"{META_KEY}.{key}")
        for key, types in (("chunk_size", int), ("cameras", list), ("privileged", bool), ("proprio", bool)):
            expect(spec.get(key), types, f"{META_KEY}.spec.{key}")
        if spec["chunk_size"] < 1:
            raise WireError(f"{META_KEY}.spec.chunk_size must be >= 1, got {spec['chunk_size']}")
        unknown = [c for c in spec["cameras"] if c not in CAMERAS]
        if unknown:
            raise WireError(f"{META_KEY}.spec.cameras must be among {list(CAMERAS)}, got {unknown}")
    except WireError as exc:
        raise BadServerReply(f"the policy server at {uri} sent bad metadata: {exc}") from None
    return meta


def server_uri(params: OpenPIParams) -> str:
    uri = params.host if params.host.startswith(("ws://", "wss://")) else f"ws://{params.host}"
    return f"{uri}:{params.port}" if params.port else uri


def connect(params: OpenPIParams) -> tuple[Any, dict[str, Any]]:
    """Open a connection and read the server's metadata, retrying refused connections for `wait_s` seconds."""
    from websockets.sync.client import connect as ws_connect

    uri = server_uri(params)
    api_key = params.api_key or os.environ.get(API_KEY_VARIABLE, "")
    headers = {"Authorization": f"Api-Key {api_key}"} if api_key else None
    # websockets 17 asks callers that keep a connection open outside a `with` block to say so
    legacy = {"legacy": True} if "legacy" in inspect.signature(ws_connect).parameters else {}
    deadline = time.monotonic() + params.wait_s
    while True:
        ws = None
        try:
            # A long ping timeout: this process answers pings from a background thread, which gets no GIL while a
            # scene compiles (tens of seconds on a loaded machine); the default 20 s would close a healthy link.
            ws = ws_connect(uri, compression=None, max_size=max_frame_bytes(params), additional_headers=headers,
                            proxy=None, open_timeout=max(10.0, params.wait_s), ping_interval=20, ping_timeout=300,
                            **legacy)
            frame = ws.recv(timeout=max(10.0, params.wait_s))
        except Exception as exc:  # noqa: BLE001 - refused, reset, bad handshake: retried until the deadline
            if ws is not None:  # connected, but no metadata came: close it before the next try
                try:
                    ws.close()
                except Exception:  # noqa: BLE001 - it is already broken
                    pass
            if frame_too_big(exc):  # the server answered: with what no retry will change
                raise BadServerReply(f"the policy server at {uri} sent metadata over max_frame_mb="
                                     f"{params.max_frame_mb:g}") from None
            if time.monotonic() >= deadline:
                raise ServerUnreachable(f"no policy server at {uri} after waiting {params.wait_s:g} s "
                                        f"({type(exc).__name__}: {exc})") from None
            time.sleep(min(0.5, max(0.0, deadline - time.monotonic())))
            continue
        try:
            return ws, read_metadata(frame, uri)
        except BadServerReply:
            ws.close()
            raise


def max_frame_bytes(params: OpenPIParams) -> int:
    return int(params.max_frame_mb * 2**20)


def resamples(metadata: dict[str, Any]) -> bool:
    """Whether a re-query of this server is a fresh sample (what a guard's re-query costs, `harness.interfaces.policy`): the
    harness server says whether its backbone samples; a plain OpenPI server's pi0 / pi0.5 draw flow-matching noise
    at every call."""
    served = metadata.get(META_KEY)
    return bool(served.get("stochastic", False)) if isinstance(served, dict) else True


class RemoteBackbone(Backbone):
    name = "served"  # a registered subclass names itself; a shared model's client takes the served backbone's name
    version = "1.0"
    Params = OpenPIParams

    @classmethod
    def available(cls) -> str | None:
        try:
            import msgpack  # noqa: F401
            import websockets  # noqa: F401
        except ImportError:
            return INSTALL_HINT
        return None

    @classmethod
    def check_params(cls, params: OpenPIParams) -> None:
        """Before anything is written: the server must answer (after `wait_s`)."""
        try:
            ws, _ = connect(params)
        except BadServerReply as exc:
            raise UsageError(f"{cls.name}: {exc}") from None
        except ServerUnreachable as exc:
            raise UsageError(f"{cls.name}: {exc}; start it (rcrm-harness serve ..., or OpenPI's scripts/serve_policy.py), "
                             "or fix host=/port=, or give it time with wait_s=") from None
        ws.close()

    def __init__(self, params: OpenPIParams) -> None:
        super().__init__(params)
        self.uri = server_uri(params)
        self._ws: Any = None
        self.metadata: dict[str, Any] = {}
        self._serial = 0
        self._episode: tuple[str, EpisodeContext] | None = None
        self._report: dict[str, Any] = {}
        self.reconnects = 0

    # -- connection -------------------------------------------------------------------------------------------------
    def load(self) -> None:
        self._ws, self.metadata = connect(self.params)
        served = self.served
        self.stochastic = resamples(self.metadata)
        if served and self.params.as_served:
            # run's own shared model: records name the backbone the user asked for, as an in-process run does
            self.name = served["backbone"]
            self.version = served["backbone_version"]

    @property
    def served(self) -> dict[str, Any] | None:
        """The harness server's description of its backbone, or None for a plain OpenPI server."""
        value = self.metadata.get(META_KEY)
        return value if isinstance(value, dict) else None

    def close(self) -> None:
        if self._ws is not None:
            self._ws.close()
            self._ws = None

    # -- the backbone interface ---------------------------------------------------------------------------------------
    def spec(self) -> BackboneSpec:
        served = self.served
        if served:
            s = served["spec"]
            return BackboneSpec(chunk_size=int(s["chunk_size"]), cameras=tuple(s["cameras"]), privileged=False,
                                proprio=bool(s["proprio"]))
        return BackboneSpec(chunk_size=self.params.chunk_size, cameras=CAMERAS, privileged=False, proprio=True)

    def reset(self, instruction: str, context: EpisodeContext) -> None:
        self._serial += 1
        self._episode = (instruction, context)
        self._report = {"server": self.uri, "round_trip_ms": [], "server_timing": []}
        if self._ws is None:
            self._ws, self.metadata = connect(self.params)
            self.reconnects += 1
            self._report["reconnected"] = True

    def request(self, obs: Observation) -> dict[str, Any]:
        """The observation map this query sends."""
        assert self._episode is not None, "act() before reset()"
        instruction, context = self._episode
        served = self.served
        if served is None:
            return {
                "observation/image": self._image(obs, "agentview"),
                "observation/wrist_image": self._image(obs, "robot0_eye_in_hand"),
                STATE_KEY: np.asarray(obs.proprio, dtype=np.float64),
                PROMPT_KEY: str(instruction),
            }
        out: dict[str, Any] = {key: np.ascontiguousarray(obs.images[cam]) for key, cam in IMAGE_KEYS.items()
                               if cam in served["spec"]["cameras"]}
        out[STATE_KEY] = np.asarray(obs.proprio, dtype=np.float64)
        out[PROMPT_KEY] = str(instruction)
        out[STEP_KEY] = int(obs.step)
        out[ROBOT_KEY] = {k: np.asarray(obs.robot[k]) for k in ROBOT_ENTRIES if k in obs.robot}
        out[EPISODE_KEY] = {"serial": self._serial, "instruction": instruction, **context.__dict__}
        return out

    def _image(self, obs: Observation, camera: str) -> np.ndarray:
        from harness.serving.wire import resize_with_pad, to_uint8

        image = np.ascontiguousarray(obs.images[camera])
        size = self.params.resize
        return to_uint8(resize_with_pad(image, size, size) if size else image)

    def act(self, obs: Observation) -> np.ndarray:
        from websockets.exceptions import ConnectionClosed

        from harness.serving.wire import pack

        if self._ws is None:
            raise ServerConnectionLost(f"no connection to {self.uri} (lost earlier in this episode)")
        frame = pack(self.request(obs))
        try:
            reply, took_ms = self._round_trip(frame)
        except (ConnectionClosed, OSError) as exc:
            self._drop()
            if frame_too_big(exc):
                raise self._bad(f"a frame over max_frame_mb={self.params.max_frame_mb:g}", obs.step) from None
            if self._report["round_trip_ms"]:  # the server held this episode's state (action queues): it is gone
                raise ServerConnectionLost(f"connection to {self.uri} lost during the query at step {obs.step}: "
                                           f"{type(exc).__name__}: {exc}") from None
            # Lost before this episode's first answer: the server holds nothing of the episode yet, so a new
            # connection loses nothing. (A connection idle through a long env build is closed by the server's
            # keepalive when the build holds the GIL past the ping timeout: seen under Ray on a loaded machine.)
            self._ws, self.metadata = connect(self.params)
            self.reconnects += 1
            self._report["reconnected_before_first_query"] = f"{type(exc).__name__}: {exc}"[:200]
            try:
                reply, took_ms = self._round_trip(frame)
            except (ConnectionClosed, OSError) as again:
                self._drop()
                if frame_too_big(again):
                    raise self._bad(f"a frame over max_frame_mb={self.params.max_frame_mb:g}", obs.step) from None
                raise ServerConnectionLost(f"connection to {self.uri} lost during the query at step {obs.step}, "
                                           f"also after reconnecting: {type(again).__name__}: {again}") from None
        self._report["round_trip_ms"].append(took_ms)
        if isinstance(reply, str):
            self._drop()
            last = [line for line in reply.strip().splitlines() if line.strip()][-1:] or ["(empty)"]
            raise RuntimeError(f"the policy server at {self.uri} failed: {last[0][:500]}")
        actions, timing = self._answer(reply, obs.step)
        if timing is not None:
            from harness.serving.wire import jsonable

            self._report["server_timing"].append(jsonable(timing))
        if self.served:
            return actions
        if actions.ndim != 2 or len(actions) < self.params.chunk_size:
            # worded as before the option was renamed: the same failure gives the same record
            raise ValueError(f"replan_steps={self.params.chunk_size}, but the server returned actions of shape "
                             f"{tuple(actions.shape)}")
        return actions[: self.params.chunk_size]

    def _answer(self, reply: bytes, step: int) -> tuple[np.ndarray, dict | None]:
        """The reply's actions, a finite k x 7 float64 chunk (k >= 1), and its `server_timing`; anything else drops
        the connection and raises `BadServerReply`."""
        from harness.serving.wire import WireError, expect, expect_array, unpack

        try:
            answer = expect(unpack(reply), dict, "a reply")
            actions = expect_array(answer.get("actions"), "actions", ndim=2, kinds="iuf", finite=True)
            if actions.shape[0] < 1 or actions.shape[1] != ACTION_DIM:
                raise WireError(f"actions must be k x {ACTION_DIM} with k >= 1, got shape {tuple(actions.shape)}")
            timing = answer.get("server_timing")
            if timing is not None:
                expect(timing, dict, "server_timing")
        except WireError as exc:
            self._drop()
            raise self._bad(str(exc), step) from None
        return np.asarray(actions, dtype=np.float64), timing

    def _bad(self, what: str, step: int) -> BadServerReply:
        return BadServerReply(f"the policy server at {self.uri} sent a bad reply at step {step}: {what}")

    def _round_trip(self, frame: bytes) -> tuple[Any, float]:
        """One query on the open connection: the reply and its round trip in milliseconds."""
        started = time.perf_counter()
        self._ws.send(frame)
        reply = self._ws.recv()
        return reply, round((time.perf_counter() - started) * 1000, 3)

    def _drop(self) -> None:
        try:
            self._ws.close()
        except Exception:  # noqa: BLE001 - it is already broken
            pass
        self._ws = None

    def episode_report(self) -> dict[str, Any] | None:
        return dict(self._report) or None

    def describe(self) -> dict[str, Any]:
        from harness.serving.wire import jsonable

        served = self.served
        if served and self.params.as_served:
            # run's own shared model: what the backbone reported when it loaded, as in-process, and where it runs
            return dict(served.get("describe") or {}) | {"served_at": self.uri, "max_batch": served.get("max_batch")}
        return {
            "server": self.uri,
            "protocol": "openpi websocket (msgpack-numpy)",
            "server_metadata": jsonable(self.metadata),
            "sends": ("what the served backbone reads, frames as rendered" if served else
                      f"OpenPI's LIBERO observation, images resize_with_pad {self.params.resize or 'off'}"),
            "executes": ("the served chunk whole" if served else f"the first {self.params.chunk_size} actions"),
        }
