"""Hostile peers, both ways. A live `rcrm-harness serve` takes frame-level attacks (garbage, lying shapes, object
dtypes, deep nesting, bad key types, an oversized frame, generated mutations of a good request, slow handshakes,
idle peers, more connections than allowed): each costs its one connection, closed with a short reason naming the
rule, while a client connected before them keeps its session, a well-formed OpenPI client is served after them by
the same process, and the server's peak memory stays put. The other way, a server that answers NaN, a wrong shape
or an oversized frame costs `--backbone openpi` one episode's error record naming the server; the worker goes on.
Real websockets on 127.0.0.1, OpenPI's own `openpi_client` as the well-formed peer."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from openpi_client import msgpack_numpy
from openpi_client.websocket_client_policy import WebsocketClientPolicy
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from harness.results.records import read_records
from tests.conftest import run_cli
from tests.openpi_test_server import METADATA, actions_for
from tests.serving import rcrm_serve

ARRAY = b"__ndarray__"
IMAGE = np.zeros((224, 224, 3), np.uint8)
GOOD = {"observation/image": IMAGE, "observation/wrist_image": IMAGE, "observation/state": np.zeros(8),
        "prompt": "pick up the black bowl"}


def _array(data: bytes, dtype, shape) -> dict:
    return {ARRAY: True, b"data": data, b"dtype": dtype, b"shape": shape}


# (frame, what the refusal must name): each one breaks one rule of the wire format or of the request's keys.
ATTACKS = [
    (b"\xc1\x00garbage", "not a valid msgpack frame"),
    (msgpack.packb({"observation/state": _array(b"\0" * 8, "<f8", [1_000_000])}), "needs 8000000 bytes, data has 8"),
    # An object array built from the peer's bytes is eight pointers the peer chose: the old decoder segfaulted here.
    (msgpack.packb({"observation/state": _array(b"A" * 64, "|O", [8])}), "'|O' is not numeric"),
    (msgpack.packb({"observation/state": _array(b"", "<f8", [-1])}), "non-negative"),
    (msgpack.packb({"observation/state": _array(b"", "|V0", [2**40, 2**20])}), "not numeric"),
    (b"\x91" * 5000 + b"\xc0", "nesting deeper than"),
    (msgpack.packb([[[]] * 60_000] * 2), "more than"),
    (msgpack.packb([1, 2]), "a request must be map"),
    (msgpack.packb({"observation/state": "eight floats"}), "observation/state must be an array"),
    (msgpack_numpy.packb({**GOOD, "observation/image": np.zeros((224, 224, 3), np.float32)}), "observation/image"),
    (msgpack_numpy.packb({**GOOD, "rcrm/episode": {"serial": "one", "instruction": "x"}}), "rcrm/episode.serial"),
    (msgpack_numpy.packb({**GOOD, "rcrm/step": 2.5}), "rcrm/step must be int"),
    (msgpack_numpy.packb({**GOOD, "prompt": 7}), "prompt must be str"),
    (msgpack_numpy.packb({**GOOD, "rcrm/robot": [np.zeros(3)]}), "rcrm/robot must be map"),
]


def _peak_rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise AssertionError("no VmHWM")


def _closed_with(ws) -> tuple[int, str]:
    with pytest.raises(ConnectionClosed) as closed:
        while True:
            ws.recv(timeout=60)
    assert closed.value.rcvd is not None, "the server dropped the connection without a close frame"
    return closed.value.rcvd.code, closed.value.rcvd.reason


def _attack(port: int, frame) -> tuple[str, int, str]:
    """Send one frame on a fresh connection: the server's text reply and its close code and reason."""
    with connect(f"ws://127.0.0.1:{port}", max_size=None, open_timeout=30, compression=None) as ws:
        ws.recv(timeout=30)  # metadata
        ws.send(frame)
        text = ws.recv(timeout=60)
        code, reason = _closed_with(ws)
    return text, code, reason


def _served(port: int, client: WebsocketClientPolicy | None = None) -> None:
    client = client or WebsocketClientPolicy(host="127.0.0.1", port=port)
    reply = client.infer(GOOD)
    assert reply["actions"].shape == (1, 7) and np.all(np.isfinite(reply["actions"]))


def test_each_bad_frame_costs_its_connection_and_the_server_serves_on(tmp_path):
    server = rcrm_serve(tmp_path, "--backbone", "zero")
    try:
        before = WebsocketClientPolicy(host="127.0.0.1", port=server.port)  # a session open through the attacks
        _served(server.port, before)
        baseline = _peak_rss_kb(server.proc.pid)
        for frame, rule in ATTACKS:
            text, code, reason = _attack(server.port, frame)
            assert text.startswith("bad frame: ") and rule in text, (rule, text)
            assert "Traceback" not in text and len(text) < 300
            assert code == 1007 and reason.startswith("bad frame: "), (code, reason)
        # Generated frames: a good request with bytes flipped, inserted or cut off, 40 of them, each answered or
        # refused by name on its own connection.
        rng = np.random.default_rng(37)
        good = msgpack_numpy.packb(GOOD)
        for _ in range(40):
            frame = bytearray(good)
            for _ in range(int(rng.integers(1, 4))):
                i = int(rng.integers(0, len(frame)))
                if rng.random() < 0.7:
                    frame[i] = int(rng.integers(0, 256))
                else:
                    del frame[i:]
            with connect(f"ws://127.0.0.1:{server.port}", max_size=None, open_timeout=30) as ws:
                ws.recv(timeout=30)
                ws.send(bytes(frame))
                reply = ws.recv(timeout=60)
                if isinstance(reply, str):
                    assert reply.startswith("bad frame: "), reply
                else:
                    assert msgpack_numpy.unpackb(reply)["actions"].shape == (1, 7)
        # An oversized frame is refused from its header (1009), before its 48 MiB are buffered.
        with connect(f"ws://127.0.0.1:{server.port}", max_size=None, open_timeout=30) as ws:
            ws.recv(timeout=30)
            try:
                ws.send(b"\0" * (48 * 2**20))
            except ConnectionClosed:
                pass  # closed while it was still sending
            code, reason = _closed_with(ws)
        assert code == 1009
        _served(server.port, before)  # the session opened before the attacks still answers
        _served(server.port)  # and a new OpenPI client is served by the same process
        assert server.proc.poll() is None
        grown_mb = (_peak_rss_kb(server.proc.pid) - baseline) / 1024
        assert grown_mb < 24, f"the server's peak memory grew by {grown_mb:.0f} MB under attack"
    finally:
        server.stop()
    log = server.log.read_text()
    assert "bad frame: array dtype '|O' is not numeric or boolean" in log  # the log names the peer's broken rule


def test_slow_idle_and_surplus_peers_are_bounded(tmp_path):
    server = rcrm_serve(tmp_path, "--backbone", "zero", "--max-connections", "2", "--handshake-timeout-s", "1",
                        "--idle-timeout-s", "5")
    uri = f"ws://127.0.0.1:{server.port}"
    try:
        with connect(uri, open_timeout=30) as first:
            # Two connections are the cap: a third is answered 503 until one of them ends.
            with connect(uri, open_timeout=30):
                with pytest.raises(InvalidStatus, match="503"):
                    connect(uri, open_timeout=30)
            deadline = time.monotonic() + 10
            while True:
                try:
                    with connect(uri, open_timeout=30):
                        break
                except InvalidStatus:
                    assert time.monotonic() < deadline, "a closed connection still counts against the cap"
                    time.sleep(0.1)
            # An idle peer (it answers pings, sends nothing) is closed after --idle-timeout-s.
            first.recv(timeout=30)  # metadata
            started = time.monotonic()
            code, reason = _closed_with(first)
            assert code == 1008 and "idle" in reason and time.monotonic() - started < 30
        # A peer that never finishes its handshake is dropped after --handshake-timeout-s.
        with socket.create_connection(("127.0.0.1", server.port), timeout=30) as raw:
            raw.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # ... and nothing more
            started = time.monotonic()
            assert raw.recv(1024) == b""
            assert time.monotonic() - started < 6  # 1 s asked (websockets' own default is 10 s)
        _served(server.port)
    finally:
        server.stop()


def test_a_failing_backbone_sends_one_line_unless_debug(tmp_path):
    common = ("--backbone", "test-raises", "--plugin", "tests.faulty_plugins", "--backbone-opt", "at_query=0")
    for debug in (False, True):
        server = rcrm_serve(tmp_path, *common, *(("--debug",) if debug else ()), name=f"raises-{debug}")
        try:
            text, code, reason = _attack(server.port, msgpack_numpy.packb(GOOD))
            assert code == 1011 and "backbone exploded on purpose" in reason
            if debug:
                assert text.startswith("Traceback") and "faulty_plugins.py" in text
            else:
                assert text == "RuntimeError: backbone exploded on purpose"
            assert server.proc.poll() is None
        finally:
            server.stop()
        assert "Traceback" in server.log.read_text() and "faulty_plugins.py" in server.log.read_text()


def test_api_keys_compare_whole_and_an_open_bind_warns(tmp_path):
    from websockets.datastructures import Headers

    from harness.serving.server import authorized, bind_warning

    assert authorized(Headers({"Authorization": "Api-Key s3cret"}), "s3cret")
    for given in ("Api-Key s3cre", "Api-Key s3cret2", "s3cret", "", "Api-Key S3CRET"):
        assert not authorized(Headers({"Authorization": given}), "s3cret"), given
    assert not authorized(Headers(), "s3cret")
    assert not authorized(Headers([("Authorization", "Api-Key s3cret"), ("Authorization", "Api-Key x")]), "s3cret")
    for host in ("0.0.0.0", "10.1.2.3", "::", "gpu-box"):
        assert "no API key" in bind_warning(host, ""), host
        assert bind_warning(host, "k") is None
    for host in ("127.0.0.1", "127.0.1.1", "::1", "localhost"):
        assert bind_warning(host, "") is None, host
    server = rcrm_serve(tmp_path, "--backbone", "zero", "--api-key", "s3cret")
    try:
        with pytest.raises(InvalidStatus, match="401"):
            connect(f"ws://127.0.0.1:{server.port}", open_timeout=30,
                    additional_headers={"Authorization": "Api-Key s3cre"})
        _served(server.port, WebsocketClientPolicy(host="127.0.0.1", port=server.port, api_key="s3cret"))
        import urllib.request

        with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/healthz", timeout=30) as reply:
            assert reply.status == 200  # no key needed to ask whether it is up
    finally:
        server.stop()


def test_serve_limits_must_be_positive():
    result = run_cli("serve", "--backbone", "zero", "--port", "0", "--max-frame-mb", "0")
    assert result.returncode == 2 and "--max-frame-mb 0.0: must be a positive number" in result.stderr


# -- the client's side: a hostile server ------------------------------------------------------------------------------
class HostileServer:
    """OpenPI's plain protocol spoken with OpenPI's own codec, in a thread of the test: the n-th query it receives
    (over all connections) is answered with `replies[n]`, later ones with a good chunk."""

    def __init__(self, replies: list[bytes], metadata: dict | None = None) -> None:
        from websockets.asyncio.server import serve

        self.replies = list(replies)
        self.queries = 0
        self.loop = asyncio.new_event_loop()
        ready = threading.Event()

        async def handler(ws) -> None:
            packer = msgpack_numpy.Packer()
            await ws.send(packer.pack(metadata if metadata is not None else METADATA))
            async for frame in ws:
                obs = msgpack_numpy.unpackb(frame)
                n, self.queries = self.queries, self.queries + 1
                await ws.send(self.replies[n] if n < len(self.replies) else
                              packer.pack({"actions": actions_for(obs["observation/state"])}))

        async def main() -> None:
            self.stop = asyncio.Event()
            async with serve(handler, "127.0.0.1", 0, compression=None, max_size=None) as server:
                self.port = server.sockets[0].getsockname()[1]
                ready.set()
                await self.stop.wait()

        self.thread = threading.Thread(target=self.loop.run_until_complete, args=(main(),), daemon=True)
        self.thread.start()
        assert ready.wait(30)

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.stop.set)
        self.thread.join(timeout=30)


def test_a_hostile_server_costs_one_episode_each_and_the_worker_goes_on(tmp_path):
    pack = msgpack_numpy.Packer().pack
    replies = [
        pack({"actions": np.full((10, 7), np.nan)}),
        pack({"actions": np.zeros((10, 6))}),
        pack({"actions": np.zeros((10, 7)), "padding": b"\0" * (9 * 2**20)}),  # over the client's 8 MiB
    ]
    server = HostileServer(replies)
    uri = f"ws://127.0.0.1:{server.port}"
    try:
        out = tmp_path / "run"
        result = run_cli("run", "--suite", "spatial", "--tasks", "0", "--workers", "1", "--no-progress",
                         "--episodes", "4", "--max-steps", "10", "--backbone", "openpi",
                         "--backbone-opt", f"port={server.port}", "--out", str(out))
    finally:
        server.close()
    assert result.returncode == 0, result.stderr[-3000:]
    records = sorted(read_records(out / "records.jsonl"), key=lambda r: r.init_index)
    assert len(records) == 4
    for record, rule in zip(records, ("NaN or infinite", "k x 7 with k >= 1, got shape (10, 6)", "max_frame_mb=8")):
        assert record.error is not None and record.error["type"] == "BadServerReply", record.error
        assert record.error["phase"] == "query" and record.steps == 0
        assert f"the policy server at {uri} sent a bad reply at step 0" in record.error["message"]
        assert rule in record.error["message"], record.error["message"]
    assert records[3].error is None and records[3].steps == 10  # the same worker, the next episode: served


def test_a_server_s_bad_metadata_is_one_line_before_the_run(tmp_path):
    from harness.errors import UsageError
    from harness.plugins.openpi import OpenPI
    from harness.serving.client import BadServerReply, OpenPIParams, connect as open_link

    bad = {"rcrm_harness": {"protocol": 1, "backbone": "x", "backbone_version": "1",
                            "spec": {"chunk_size": 8, "cameras": ["/etc/passwd"], "privileged": False,
                                     "proprio": True}}}
    server = HostileServer([], metadata=bad)
    try:
        with pytest.raises(BadServerReply, match=r"sent bad metadata: rcrm_harness.spec.cameras must be among"):
            open_link(OpenPIParams(port=server.port))
        with pytest.raises(UsageError, match=f"openpi: the policy server at ws://127.0.0.1:{server.port}"):
            OpenPI.check_params(OpenPIParams(port=server.port))  # `--backbone openpi`, the client under its name
    finally:
        server.close()
