"""Firmware benchmark: flash/RAM use, worst PD_SCK high time, highest gap-free frame rate per backend, and a
10-simulated-minute soak with the six HX711 oscillators spread over ±5 % (no wrong value, no lost frame), and
the stack's depth against the SRAM the static data leaves (target: at least 100 B left)."""

from __future__ import annotations

import json
import subprocess
import time

import numpy as np
from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc
from shapesense.sim.firmware.board import FIRMWARE_DIR, ChipFaults, Injection, build, run_for, stack_headroom, start_run

ANALOG_RATES_HZ = [500, 600, 650, 700, 725, 750, 800, 900, 1000]
SOAK_CLOCK_SPREAD = [-0.05, 0.031, 0.048, -0.012, 0.017, -0.037]  # the chips' rates, relative (real ones: ±5 %)
SOAK_PHASE_SEED = 7  # the chips' first conversions, uniform over one 80/s period
SOAK_S = 600.0


def _rate(samples: list[p.Sample]) -> float:
    return (len(samples) - 1) / ((samples[-1].mcu_time_us - samples[0].mcu_time_us) / 1e6)


def size() -> dict:
    """Flash and static RAM use, from ``make -C firmware size``."""
    out = subprocess.run(["make", "-s", "-C", str(FIRMWARE_DIR), "size"], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def hx711(rate_hz: float, seconds: float) -> dict:
    """Streams the HX711 backend and measures rate, gaps and the PD_SCK high time."""
    start = time.perf_counter()
    run = run_for(seconds + 0.3, rate_hz=rate_hz, injections=[Injection.command(0.2, p.start_command())])
    wall = time.perf_counter() - start
    samples = run.samples()
    return {
        "strap_hz": rate_hz,
        "frames": len(samples),
        "measured_hz": round(_rate(samples), 3),
        "gaps": p.frames_lost(samples),
        "max_sck_high_us": run.stats["max_sck_high_us"],
        "powerdowns": run.stats["powerdowns"],
        "sim_speed_x_realtime": round((seconds + 0.3) / wall, 2),
    }


def analog(rate_hz: int, seconds: float) -> dict:
    """Streams the analog backend at ``rate_hz`` and measures the delivered rate and gaps."""
    injections = [
        Injection.command(0.05, p.set_backend_command(pc.BACKEND_ANALOG)),
        Injection.command(0.1, p.set_analog_rate_command(rate_hz, 0)),
        Injection.command(0.2, p.start_command()),
    ]
    samples = [s for s in run_for(seconds + 0.3, injections=injections).samples() if s.mcu_time_us > 0.3e6]
    return {
        "set_hz": rate_hz,
        "frames": len(samples),
        "measured_hz": round(_rate(samples), 2),
        "gaps": p.frames_lost(samples),
    }


def stack(seconds: float) -> dict:
    """The deepest stack and the SRAM left above the static data while streaming at 80/s and answering
    every kind of command, 40 PINGs back to back and bad frames (sim/firmware/board.py stack_headroom)."""
    injections = [Injection.command(0.2, p.start_command())]
    injections += [Injection.command(0.5 + 0.001 * i, p.ping_command(i)) for i in range(40)]
    injections += [
        Injection.command(1.0, p.set_patch_id_command("SS-STACK")),
        Injection.command(1.2, p.hello_command()),
        Injection(1.4, p.raw_frame(0x7E, b"")),
        Injection(1.6, b"\x13\x37" * 50 + b"\x00"),
        Injection.command(1.8, p.set_backend_command(pc.BACKEND_ANALOG)),
        Injection.command(2.2, p.set_backend_command(pc.BACKEND_HX711)),
    ]
    return stack_headroom(run_for(seconds, injections=injections))


def start_soak(seconds: float):
    """Starts the spread-oscillator soak in the background (it runs beside the other measurements)."""
    phases = list(np.random.default_rng(SOAK_PHASE_SEED).uniform(0, 12_500, 6))
    chips = ChipFaults(spread=SOAK_CLOCK_SPREAD, phase_us=phases)
    return start_run(seconds + 0.5, injections=[Injection.command(0.2, p.start_command())], chips=chips)


def soak_figures(running, seconds: float) -> dict:
    """What the soak's stream shows: wrong values (a reading that is not its chip's next conversion),
    mis-clocked reads, conversions completed under a burst, lost frames, the frame rate against the slowest
    chip's."""
    run = running.result(timeout_s=4 * seconds + 120)
    samples = run.samples()
    chips = run.stats["chips"]
    return {
        "simulated_s": seconds,
        "frames": len(samples),
        "wrong_values": len(run.wrong_values()),
        "busy_edges": sum(c["busy_edges"] for c in chips),
        "overclocked": sum(c["overclocked"] for c in chips),
        "mid_burst_conversions": sum(c["skipped"] for c in chips),  # completed under PD_SCK: a mixed value
        "frames_lost": p.frames_lost(samples),
        "bad_frames": run.decoder.stats.bad_frames,
        "measured_hz": round(_rate(samples), 3),
        "slowest_chip_hz": round(80 * (1 + min(SOAK_CLOCK_SPREAD)), 3),
        "all_six_fresh_fraction": round(sum(s.fresh_mask == 0x3F for s in samples) / max(len(samples), 1), 4),
    }


def run_benchmark(quick: bool = False) -> dict:
    """Runs every firmware measurement; returns the figures."""
    build()
    soak_s = 30.0 if quick else SOAK_S
    soak = start_soak(soak_s)
    seconds = 3.0 if quick else 10.0
    sweep = [analog(rate, 1.0 if quick else 3.0) for rate in ANALOG_RATES_HZ]
    gap_free = [r for r in sweep if r["gaps"] == 0]
    sample_frame = p.encode_frame(p.Sample(0, 0, (0,) * 6))
    return {
        "size": size(),
        "hx711_80": hx711(80, seconds),
        "hx711_10": hx711(10, seconds),
        "analog_sweep": sweep,
        "analog_max_gap_free_hz": max((r["measured_hz"] for r in gap_free), default=0),
        "sample_frame_bytes": len(sample_frame),
        "line_limit_frames_per_s_simavr": round(250000 / 11 / len(sample_frame), 1),
        "line_limit_frames_per_s_8n1": round(250000 / 10 / len(sample_frame), 1),
        "stack": stack(3.0),
        "soak": soak_figures(soak, soak_s),
    }


def summary(result: dict) -> str:
    """Human-readable lines for the terminal."""
    s, h80, h10, k = result["size"], result["hx711_80"], result["hx711_10"], result["soak"]
    return "\n".join(
        [
            f"flash {s['flash_bytes']} / {s['flash_budget']} B, static RAM {s['ram_bytes']} / {s['ram_budget']} B",
            f"stack at most {result['stack']['deepest_stack_bytes']} B deep (streaming, every command, 40 PINGs back"
            f" to back, bad frames): {result['stack']['headroom_bytes']} B of the {result['stack']['sram_bytes']} B"
            " SRAM left free",
            f"HX711 80/s: {h80['measured_hz']} frames/s, {h80['gaps']} gaps, "
            f"max PD_SCK high {h80['max_sck_high_us']} us",
            f"HX711 10/s: {h10['measured_hz']} frames/s, {h10['gaps']} gaps",
            f"analog: highest gap-free {result['analog_max_gap_free_hz']} frames/s "
            f"(line limit {result['line_limit_frames_per_s_simavr']}/s in simavr)",
            f"sample frame {result['sample_frame_bytes']} bytes on the wire",
            f"soak {k['simulated_s']:.0f} simulated s, clocks ±5 %: {k['wrong_values']} wrong values, "
            f"{k['busy_edges']} mis-clocked reads, {k.get('mid_burst_conversions')} conversions under a burst,"
            f" {k['frames_lost']} frames lost, {k['measured_hz']} frames/s "
            f"(slowest chip {k['slowest_chip_hz']})",
        ]
    )
