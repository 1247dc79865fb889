"""``warpgs`` command line. The verbs (train, render, eval, export) arrive with the trainer."""

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    from warpgs import __version__

    p = argparse.ArgumentParser(
        prog="warpgs",
        description="Gaussian splatting with deferred reflection, in NVIDIA Warp (CPU and CUDA).",
    )
    p.add_argument("--version", action="version", version=f"warpgs {__version__}")
    p.add_subparsers(dest="command", metavar="COMMAND")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
