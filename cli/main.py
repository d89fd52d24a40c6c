"""The ``shapesense`` console command: one entry point, one subcommand per task.

Each subcommand lives in its own module, which exposes ``configure(parser)`` and
``run(args) -> int``. Modules keep their heavy imports (torch, OpenCV) inside ``run``
so that ``shapesense --help`` and the daemon stay light.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from shapesense import __version__
from shapesense.host.errors import ShapeSenseError

# name -> (module implementing it, one-line help). Order is the order shown in --help.
COMMANDS: dict[str, tuple[str, str]] = {
    "protocol": (
        "shapesense.host.protocol_cli",
        "decode a captured byte stream (tools/ generates the protocol files: firmware/PROTOCOL.md)",
    ),
    "firmware": ("shapesense.sim.firmware.cli", "run the real firmware in the simavr AVR simulator"),
    "sim": ("shapesense.sim.sim_cli", "the digital twin: simulated datasets and sensor arrays"),
    "demo": ("shapesense.demo", "a virtual patch (or the firmware in simavr), the daemon, text and 3-D views"),
    "bench": ("shapesense.bench", "run benchmarks and write their figures as JSON"),
    "run": ("shapesense.host.run_cli", "the daemon: read the patch, run its model, serve shapes on a socket"),
    "watch": ("shapesense.host.watch_cli", "print the shapes a running daemon serves"),
    "record": ("shapesense.host.record_cli", "record a session from a running daemon, for `sim device --replay`"),
    "patch-id": ("shapesense.host.patch_id_cli", "show the connected patch's id, or set it through the daemon"),
    "port": ("shapesense.host.port_cli", "make the running daemon serve another patch's port, or stop serving one"),
    "view": ("shapesense.view.view_cli", "the live 3-D view of the patch in a browser (a client of the daemon)"),
    "calibrate": ("shapesense.calibration.calibrate_cli", "calibrate the stereo rig (commissioning)"),
    "commission": ("shapesense.calibration.commission_cli", "commission a patch: collect, adapt, verify, install"),
    "jig": ("shapesense.calibration.jig.cli", "the printed bending jig for camera-free commissioning: formers, STL"),
    "train": ("shapesense.models.model_cli:train", "train a base model on a dataset"),
    "adapt": ("shapesense.models.model_cli:adapt", "adapt a base model's decoder to a new patch"),
    "evaluate": ("shapesense.models.model_cli:evaluate", "evaluate a model on a dataset"),
    "statistics": ("shapesense.models.model_cli:statistics", "write a base model's input statistics into its card"),
}  # "module" has configure/run; "module:name" has configure_name/run_name


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Builds the argument parser with every registered subcommand (only: configures that one alone, so that a
    command imports its own module and no other's)."""
    parser = argparse.ArgumentParser(
        prog="shapesense", description="ShapeSense: the 3-D shape of a strain-gauge patch, live."
    )
    parser.add_argument("--version", action="version", version=f"shapesense {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        if only is not None and name != only:
            continue
        module_path, _, entry = module_name.partition(":")
        module = importlib.import_module(module_path)
        suffix = f"_{entry}" if entry else ""
        getattr(module, f"configure{suffix}")(command_parser)
        command_parser.set_defaults(_run=getattr(module, f"run{suffix}"))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs the command line; returns the process exit status."""
    words = [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith("-")]
    parser = build_parser(words[0] if words and words[0] in COMMANDS else None)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except ShapeSenseError as exc:  # a product error no command caught: its message, never a traceback
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
