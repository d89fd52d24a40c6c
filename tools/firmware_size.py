#!/usr/bin/env python3
"""Prints flash and static RAM use of a firmware ELF; exits 1 above budget. Usage: ELF FLASH_MAX RAM_MAX."""

import json
import subprocess
import sys


def sections(elf: str) -> dict[str, int]:
    """Section name -> size in bytes, from avr-size -A."""
    out = subprocess.run(["avr-size", "-A", elf], check=True, capture_output=True, text=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes


def main() -> int:
    elf, flash_max, ram_max = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    s = sections(elf)
    flash = s.get(".text", 0) + s.get(".data", 0)
    ram = s.get(".data", 0) + s.get(".bss", 0) + s.get(".noinit", 0)
    report = {"flash_bytes": flash, "flash_budget": flash_max, "ram_bytes": ram, "ram_budget": ram_max}
    print(f"flash {flash} / {flash_max} bytes, static RAM {ram} / {ram_max} bytes")
    print(json.dumps(report))
    if flash >= flash_max or ram >= ram_max:
        print("over budget", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
