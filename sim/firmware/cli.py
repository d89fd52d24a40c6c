"""``shapesense firmware``: run the real firmware in simavr, for a fixed time or on a pseudo-terminal."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    sub = parser.add_subparsers(dest="action", required=True)
    run_p = sub.add_parser("run", help="simulate a fixed time and summarise the stream")
    run_p.add_argument("--seconds", type=float, default=5.0)
    run_p.add_argument("--rate", type=float, default=80, help="HX711 RATE strap: 10 or 80 samples/s")
    run_p.add_argument("--analog", type=int, metavar="HZ", help="use the analog backend at this rate")
    run_p.add_argument("--out", type=Path, help="write the raw UART bytes here")
    pty_p = sub.add_parser("pty", help="bridge the simulated UART to a pty until Ctrl-C")
    pty_p.add_argument("--link", type=Path, required=True, help="symlink to create for the port")
    pty_p.add_argument("--rate", type=float, default=80)
    pty_p.add_argument("--eeprom", type=Path, help="EEPROM image kept across runs")
    pty_p.add_argument(
        "--bootloader",
        nargs="?",
        type=Path,
        const=Path("optiboot"),
        metavar="HEX",
        help="an Uno's bootloader in the boot section (default: Debian's Optiboot), so that `make flash PORT=LINK`"
        " flashes the simulated board; the board then resets whenever a program opens the port, as an Uno does",
    )
    pty_p.add_argument(
        "--reset-on-open", action="store_true", help="reset whenever a program opens the port (an Uno's DTR line)"
    )
    pty_p.add_argument(
        "--tx-log", type=Path, help="write every byte the board sends here too, also while no program has the port open"
    )


def run(args: argparse.Namespace) -> int:
    """Runs the chosen action."""
    from shapesense.host import protocol as p
    from shapesense.host import protocol_constants as pc
    from shapesense.sim.firmware.board import OPTIBOOT_HEX, Injection, SimulatedBoard, run_for

    if args.action == "pty":
        bootloader = OPTIBOOT_HEX if args.bootloader == Path("optiboot") else args.bootloader
        if bootloader is not None and not bootloader.exists():
            print(f"error: no bootloader at {bootloader} (Debian: apt install arduino-core-avr)", file=sys.stderr)
            return 2
        reset = True if args.reset_on_open else None
        options = {"rate_hz": args.rate, "eeprom": args.eeprom, "bootloader": bootloader, "reset_on_open": reset}
        options["tx_log"] = args.tx_log
        with SimulatedBoard(args.link, **options):
            behind = f", behind {bootloader.name}: `make flash PORT={args.link}` flashes it" if bootloader else ""
            print(f"simulated board on {args.link}{behind} (Ctrl-C to stop)", flush=True)
            signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
            while True:
                time.sleep(1)
    injections = []
    if args.analog:
        injections += [
            Injection.command(0.05, p.set_backend_command(pc.BACKEND_ANALOG)),
            Injection.command(0.1, p.set_analog_rate_command(args.analog, 0)),
        ]
    injections.append(Injection.command(0.15, p.start_command()))
    run_result = run_for(args.seconds, rate_hz=args.rate, injections=injections)
    if args.out:
        args.out.write_bytes(run_result.wire)
    samples = run_result.samples()
    print(f"{len(run_result.wire)} bytes, {len(samples)} sample frames, decoder: {run_result.decoder.stats}")
    if len(samples) > 1:
        span = (samples[-1].mcu_time_us - samples[0].mcu_time_us) / 1e6
        print(f"frame rate {(len(samples) - 1) / span:.2f}/s, last: {samples[-1]}")
    print(f"max PD_SCK high {run_result.stats['max_sck_high_us']:.2f} us")
    return 0
