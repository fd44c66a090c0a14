"""``quad-offboard keygen FILE``: a new MAVLink 2 signing key (64 hex digits, mode 600) for
``fly --signing-key FILE`` and ``quad-sitl --signing-key FILE`` (the autopilot needs the same key)."""

from __future__ import annotations

import argparse
import sys

from quad_offboard.link.signing import generate_key, key_id, load_key

HELP = "create a MAVLink 2 signing key file (mode 600) for fly and the SITL"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="where to write the key (never overwritten)")


def run(args: argparse.Namespace) -> int:
    try:
        path = generate_key(args.file)
    except FileExistsError:
        print(f"quad-offboard keygen: {args.file} exists; keys are never overwritten (remove it first)",
              file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"quad-offboard keygen: cannot write {args.file}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    # the key itself is never printed: only its fingerprint, to compare the two ends
    print(f"signing key written to {path} (fingerprint {key_id(load_key(path))}); give the same file to "
          "the autopilot (quad-sitl --signing-key, PX4/ArduPilot: MAVLink signing setup)")
    return 0
