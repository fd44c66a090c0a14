"""``quad-offboard impair``: a UDP relay on loopback that drops, delays (with jitter), reorders,
duplicates and corrupts datagrams and blacks the link out, between an autopilot (or the SITL) and the
app, in both directions (quad_offboard/link/impair.py).

    quad-sitl --offboard-remote 14541 &                      # the SITL sends to the relay
    quad-offboard impair --listen 14541 --to 14540 --drop 0.05 --delay 20 --jitter 5 &
    quad-offboard fly --connect udpin://127.0.0.1:14540 --scenario circle
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys

from quad_offboard.link.impair import Impairment, ImpairmentRelay, ImpairmentSpec, parse_blackouts

HELP = "UDP link impairment relay (loss, delay, jitter, reorder, duplicate, corrupt, blackouts) on loopback"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", type=int, required=True, metavar="PORT",
                   help="port the autopilot sends to (the SITL's --offboard-remote)")
    p.add_argument("--to", type=int, required=True, metavar="PORT", help="the app's udpin port")
    p.add_argument("--drop", type=float, default=0.0, metavar="P", help="loss probability per datagram")
    p.add_argument("--delay", type=float, default=0.0, metavar="MS", help="one-way delay, ms")
    p.add_argument("--jitter", type=float, default=0.0, metavar="MS", help="uniform +- jitter on the delay, ms")
    p.add_argument("--reorder", type=float, default=0.0, metavar="P", help="probability of holding one back")
    p.add_argument("--duplicate", type=float, default=0.0, metavar="P", help="probability of a duplicate")
    p.add_argument("--corrupt", type=float, default=0.0, metavar="P", help="probability of a flipped bit")
    p.add_argument("--blackout", action="append", default=[], metavar="START:DUR",
                   help="nothing passes from START for DUR seconds, counted from the app's first datagram "
                   "(repeatable)")
    p.add_argument("--direction", choices=("both", "up", "down"), default="both",
                   help="impair app->autopilot (up), autopilot->app (down) or both")
    p.add_argument("--hostile", type=float, default=0.0, metavar="N",
                   help="fuzz the app: N hostile datagrams (garbage, bad CRC, truncated and oversized frames, "
                   "NaN/Inf/1e30 state, stale and future stamps, other systems, a second autopilot) after each "
                   "autopilot datagram, from the autopilot's address; every setpoint sent back is checked finite")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until SIGINT)")
    p.add_argument("--json", metavar="FILE", help="write the counters as JSON at exit (- = stdout)")


def run(args: argparse.Namespace) -> int:
    try:
        imp = Impairment(drop=args.drop, delay_ms=args.delay, jitter_ms=args.jitter, reorder=args.reorder,
                         duplicate=args.duplicate, corrupt=args.corrupt, blackouts=parse_blackouts(args.blackout))
    except ValueError as exc:
        print(f"quad-offboard impair: {exc}", file=sys.stderr)
        return 2
    spec = ImpairmentSpec(up=imp if args.direction in ("both", "up") else Impairment(),
                          down=imp if args.direction in ("both", "down") else Impairment(), seed=args.seed,
                          hostile_per_datagram=args.hostile)
    return asyncio.run(_serve(args, spec))


async def _serve(args: argparse.Namespace, spec: ImpairmentSpec) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        relay = ImpairmentRelay(("127.0.0.1", args.listen), ("127.0.0.1", args.to), spec)
        async with relay:
            print(f"impair ready: 127.0.0.1:{relay.port} -> 127.0.0.1:{args.to}", flush=True)
            try:
                await asyncio.wait_for(stop.wait(), args.duration)
            except TimeoutError:
                pass
    except OSError as exc:
        print(f"quad-offboard impair: cannot bind 127.0.0.1:{args.listen}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    doc: dict = {k: vars(v) for k, v in relay.stats.items()}
    if relay.hostile is not None:
        doc["hostile_sent"] = dict(relay.hostile.sent)
        doc["setpoints_checked"] = relay.setpoints_checked
        doc["nonfinite_setpoints"] = relay.nonfinite_setpoints
    text = json.dumps(doc)
    if args.json == "-":
        print(text, flush=True)
    elif args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    print("impair: " + "; ".join(f"{d}: {s.received} in, {s.delivered} out, {s.dropped} dropped, "
                                 f"{s.blacked_out} in blackout" for d, s in relay.stats.items()), file=sys.stderr)
    return 0
