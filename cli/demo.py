"""``shapesense demo``: the patch firmware running in simavr on a pty, read live over pyserial.

The six emulated HX711s are fed by the digital twin (a smooth random sequence of deformations read
through array a's gauges and bridges); the demo identifies the board (HELLO), starts streaming and
shows the readings, the frame rate and the link counters as text.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("--seconds", type=float, default=0, help="stop after this long (default: until Ctrl-C)")
    parser.add_argument("--rate", type=float, default=80, help="HX711 RATE strap: 10 or 80 samples/s")


def run(args: argparse.Namespace) -> int:
    """Runs the demo until Ctrl-C or --seconds."""
    import serial
    from shapesense.host import protocol as p
    from shapesense.host import protocol_constants as pc
    from shapesense.sim.firmware_patch import FirmwarePatch

    with tempfile.TemporaryDirectory(prefix="shapesense-demo-") as tmp:
        link = Path(tmp) / "ttyPATCH"
        print("building and starting the firmware in simavr ...", flush=True)
        with (
            FirmwarePatch(link, rate_hz=args.rate),
            serial.Serial(str(link), pc.BAUD_RATE, timeout=0.05) as port,
        ):
            decoder = p.FrameDecoder()
            port.write(p.encode_frame(p.hello_command()) + p.encode_frame(p.start_command()))
            start = last_print = time.monotonic()
            frames, first_seq, last = 0, None, None
            try:
                while not args.seconds or time.monotonic() - start < args.seconds:
                    for message in decoder.feed(port.read(512)):
                        if isinstance(message, p.Hello):
                            print(
                                f"patch: protocol v{message.protocol_version}, firmware "
                                f"{'.'.join(map(str, message.firmware_version))}, build {message.build_id:08x}, "
                                f"backend {message.backend}, id {message.patch_id or '(unset)'}"
                            )
                        elif isinstance(message, p.Sample):
                            frames += 1
                            first_seq = message.sequence if first_seq is None else first_seq
                            last = message
                    now = time.monotonic()
                    if last and now - last_print >= 0.5:
                        last_print = now
                        lost = (last.sequence - first_seq + 1) - frames
                        cells = " ".join(f"{r:+9d}" for r in last.readings)
                        print(
                            f"t={now - start:5.1f}s seq={last.sequence:5d} [{cells}] "
                            f"{frames / (now - start):5.1f} frames/s lost={lost} bad={decoder.stats.bad_frames}",
                            flush=True,
                        )
            except KeyboardInterrupt:
                pass
            port.write(p.encode_frame(p.stop_command()))
    print(f"stopped: {frames} frames, {decoder.stats.bad_frames} bad frames")
    return 0
