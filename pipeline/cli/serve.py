"""``hdhair serve``: the local web app (upload a photo, watch the run, fix the mask, turn the
hair in 3-D, download the files); :mod:`pipeline.serve`."""
from __future__ import annotations


def _cmd_serve(args) -> int:
    from pipeline.serve.server import parse_ttl, serve

    return serve(host=args.host, port=args.port, workers=args.workers, queue=args.queue,
                 max_upload_mb=args.max_upload_mb, runs_dir=args.runs_dir, ttl_s=parse_ttl(args.ttl),
                 device=args.device, threads=args.threads)


def _positive(kind):
    def check(text):
        v = kind(text)
        if v < 0:
            import argparse

            raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
        return v

    return check


def register(subparsers) -> None:
    """``hdhair serve [--host 127.0.0.1] [--port 8765] [--workers 1] [--queue 8] [--max-upload-mb 20]
    [--runs-dir DIR] [--ttl 24h] [--device D] [--threads N]``."""
    p = subparsers.add_parser(
        "serve", help="the local web app: drop a photo in the browser, get 3-D hair",
        description="Serve a page on this machine: upload a portrait (or use the example), watch each "
                    "stage, fix the hair mask and run again, turn the strands in 3-D, download the files. "
                    "Needs the optional extra [serve].")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only; 0.0.0.0 exposes it "
                        "to the network, with no authentication)")
    p.add_argument("--port", type=_positive(int), default=8765, help="port (default 8765; 0: any free port)")
    p.add_argument("--workers", type=int, default=1, help="worker processes running jobs (default 1)")
    p.add_argument("--queue", type=_positive(int), default=8,
                   help="runs that may wait for a worker; more are answered 503 (default 8)")
    p.add_argument("--max-upload-mb", type=float, default=20.0, help="largest upload in MB (default 20)")
    p.add_argument("--runs-dir", default=None, help="folder of the runs (default ~/.cache/hdhair/runs)")
    p.add_argument("--ttl", default="24h", help="finished runs are removed after this long (default 24h; 0 keeps them)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    p.add_argument("--threads", type=_positive(int), default=0,
                   help="torch threads per worker (default: the CPU cores shared among the workers)")
    p.set_defaults(func=_cmd_serve)
