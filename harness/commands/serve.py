"""`rcrm-harness serve`: one loaded backbone behind OpenPI's websocket protocol, for many simulators.

    rcrm-harness serve --backbone lerobot --backbone-opt path=ckpt/act --port 8000
    rcrm-harness run --suite spatial --backbone openpi --backbone-opt port=8000      # on any machine that reaches it
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from harness.commands.options import add_backbone_options
from harness.errors import UsageError
from harness.interfaces.params import parse_params, split_assignments
from harness.interfaces.registry import build_registry
from harness.serving.server import Limits


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="serve a backbone over OpenPI's websocket protocol", description=__doc__)
    add_backbone_options(p, required=True, help="backbone name (see list); not a privileged one")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; 0.0.0.0 for other machines)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000, OpenPI's; 0 = any free port)")
    p.add_argument("--api-key", default=os.environ.get("RCRM_HARNESS_API_KEY", ""),
                   help="refuse clients without `Authorization: Api-Key KEY` (default: $RCRM_HARNESS_API_KEY, or none)")
    p.add_argument("--max-batch", default="1",
                   help="queries of different clients per forward pass: 1 (default: every query alone, so records "
                   "do not depend on which queries arrived together), N, or auto (what the backbone declares)")
    p.add_argument("--max-wait-ms", type=float, default=5.0,
                   help="how long a query waits for others to share its forward pass (default 5 ms)")
    limits = Limits()
    p.add_argument("--max-frame-mb", type=float, default=limits.max_frame_mb,
                   help=f"largest frame a client may send, in MiB (default {limits.max_frame_mb:g}; a query of the "
                   "harness's client is ~0.4); a larger one closes its connection before it is read")
    p.add_argument("--max-connections", type=int, default=limits.max_connections,
                   help=f"clients served at once (default {limits.max_connections}); one more is answered HTTP 503")
    p.add_argument("--handshake-timeout-s", type=float, default=limits.handshake_timeout_s,
                   help=f"time a client has to finish the websocket handshake (default {limits.handshake_timeout_s:g})")
    p.add_argument("--idle-timeout-s", type=float, default=limits.idle_timeout_s,
                   help=f"a client that sends no frame for this long is disconnected (default {limits.idle_timeout_s:g})")
    p.add_argument("--debug", action="store_true",
                   help="send a failing query's full traceback to the client (default: one line; the log keeps it)")
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE", help="load an unpackaged plugin module")
    p.add_argument("--ready-file", help=argparse.SUPPRESS)  # the bound port is written here once serving (run's own server)
    p.add_argument("--exit-with", type=int, help=argparse.SUPPRESS)  # stop when this process is gone
    p.set_defaults(handler=main)


def load_backbone(name: str, options: list[str] | None, plugins: tuple[str, ...]):
    """The named backbone, checked and loaded; every problem the user can fix is a `UsageError`."""
    registry = build_registry(plugins)
    entry = registry.get("backbone", name)
    cls = entry.cls
    missing = cls.available()
    if missing:
        raise UsageError(f"backbone '{name}' cannot load here: {missing}")
    params = parse_params(cls.Params, split_assignments(options, flag="--backbone-opt"), owner=f"backbone {name}")
    cls.check_params(params)
    backbone = cls(params)
    if backbone.spec().privileged:
        raise UsageError(f"backbone '{name}' is privileged: it reads the simulator itself, which cannot be sent over a "
                         "network; serve a backbone that reads cameras and proprio")
    backbone.load()
    return backbone


def _max_batch(text: str) -> int | None:
    """`auto` -> None (the backbone's own `max_batch`), else an integer >= 1."""
    if text == "auto":
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise UsageError(f"--max-batch {text}: must be auto or an integer >= 1")
    return value


def _limits(args: argparse.Namespace) -> Limits:
    """What one client may cost, from the options; every value must be positive (and finite)."""
    for flag, value in (("--max-frame-mb", args.max_frame_mb), ("--max-connections", args.max_connections),
                        ("--handshake-timeout-s", args.handshake_timeout_s), ("--idle-timeout-s", args.idle_timeout_s)):
        if not 0 < value < float("inf"):
            raise UsageError(f"{flag} {value}: must be a positive number")
    return Limits(max_frame_mb=args.max_frame_mb, max_connections=args.max_connections,
                  handshake_timeout_s=args.handshake_timeout_s, idle_timeout_s=args.idle_timeout_s)


def main(args: argparse.Namespace) -> int:
    from harness.serving.server import run_server

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port}: must be in 0..65535")
    max_batch = _max_batch(args.max_batch)
    if args.max_wait_ms < 0:
        raise UsageError(f"--max-wait-ms {args.max_wait_ms}: must be >= 0")
    limits = _limits(args)
    try:
        import websockets  # noqa: F401
    except ImportError:
        raise UsageError("serving needs websockets and msgpack: pip install 'rcrm-harness[openpi]'") from None
    from harness.infra.render_threads import configure_render_threads

    # Before torch is imported: the compute threads of one in-process worker, so that a served model computes
    # what `run --workers 1` computes (a CPU's float reductions depend on the thread count).
    configure_render_threads(1)
    backbone = load_backbone(args.backbone, args.backbone_opt, tuple(args.plugin))

    def ready(port: int) -> None:
        if args.ready_file:
            tmp = Path(f"{args.ready_file}.tmp")
            tmp.write_text(str(port))
            os.replace(tmp, args.ready_file)

    try:
        run_server(backbone, args.host, args.port, max_wait_s=args.max_wait_ms / 1000, max_batch=max_batch,
                   api_key=args.api_key, limits=limits, debug=args.debug, on_ready=ready, exit_with=args.exit_with)
    except OSError as exc:
        raise UsageError(f"cannot serve on {args.host}:{args.port}: {exc.strerror or exc}") from None
    except KeyboardInterrupt:
        return 0
    return 0
