"""Builds an Arduino sketch folder as the Arduino IDE does, from the installed core's own recipes.

The IDE's flags are not ours to choose: they are the `recipe.*.pattern` lines of the platform's
platform.txt and the board's boards.txt entries (Debian's arduino-core-avr here). This tool expands those
recipes and runs them, with the sketch folder's platform.local.txt on top (the IDE reads one beside
platform.txt; firmware/platform.local.txt says why ShapeSense needs one). The sketch's .ino files become
one .cpp behind `#include <Arduino.h>`, every .c/.cpp/.S under the sketch's src/ is compiled, the core
is compiled into core.a, and the link, objcopy and size recipes follow.
Usage: python tools/arduino_sketch.py SKETCH_DIR BUILD_DIR [--board uno].
"""

from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
from pathlib import Path

PLATFORM = Path("/usr/share/arduino/hardware/arduino/avr")
IDE_VERSION = "10819"  # the IDE version the recipes' -DARDUINO= reports (Arduino 1.8.19)
SOURCES = (".c", ".cpp", ".S")


def read_properties(path: Path, prefix: str = "") -> dict[str, str]:
    """key=value lines of an Arduino properties file; with prefix, only those keys, the prefix removed."""
    props = {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#") or "=" not in line:
            continue
        key, value = line.split("=", 1)
        if prefix and not key.startswith(prefix):
            continue
        props[key[len(prefix) :]] = value
    return props


def expand(pattern: str, props: dict[str, str]) -> str:
    """Substitutes {key} from props until nothing known is left."""
    for _ in range(20):
        expanded = re.sub(r"\{([^{}]+)\}", lambda m: props.get(m.group(1), m.group(0)), pattern)
        if expanded == pattern:
            return expanded
        pattern = expanded
    return pattern


def run(recipe: str, props: dict[str, str], **values: str) -> str:
    """Runs one recipe with extra values; returns its stdout."""
    command = shlex.split(expand(props[recipe], {**props, **values}))
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode:
        raise RuntimeError(f"{recipe} failed: {' '.join(command)}\n{result.stderr}")
    return result.stdout


def compile_all(sources: list[Path], out_dir: Path, props: dict[str, str], root: Path) -> list[Path]:
    """Objects of the sources, by the recipe for each extension."""
    objects = []
    for source in sources:
        obj = out_dir / (source.relative_to(root).as_posix().replace("/", "_") + ".o")
        recipe = {".c": "recipe.c.o.pattern", ".cpp": "recipe.cpp.o.pattern", ".S": "recipe.S.o.pattern"}
        run(recipe[source.suffix], props, source_file=str(source), object_file=str(obj))
        objects.append(obj)
    return objects


def build(sketch: Path, out: Path, board: str = "uno") -> dict:
    """Builds the sketch folder into out/ (NAME.elf, NAME.hex); returns the size figures."""
    sketch, out = sketch.resolve(), out.resolve()
    name = sketch.name
    inos = sorted(sketch.glob("*.ino"))
    if not (sketch / f"{name}.ino").exists():
        raise ValueError(f"{sketch} is not a sketch folder: it needs {name}.ino")
    props = read_properties(PLATFORM / "platform.txt")
    props.update(read_properties(PLATFORM / "boards.txt", f"{board}."))
    if (sketch / "platform.local.txt").exists():
        props.update(read_properties(sketch / "platform.local.txt"))
    core = PLATFORM / "cores" / props["build.core"]
    variant = PLATFORM / "variants" / props["build.variant"]
    props.update(
        {
            "runtime.ide.version": IDE_VERSION,
            "runtime.platform.path": str(PLATFORM),
            "build.arch": "AVR",
            "build.path": str(out),
            "build.project_name": name,
            "archive_file": "core.a",
            "includes": f'"-I{core}" "-I{variant}"',
        }
    )
    for sub in ("sketch", "core"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    merged = out / "sketch" / f"{name}.ino.cpp"  # the IDE's .ino preprocessing (no prototypes needed here)
    merged.write_text("#include <Arduino.h>\n" + "".join(f'#line 1 "{p}"\n{p.read_text()}\n' for p in inos))
    sources = [merged] + sorted(p for p in (sketch / "src").rglob("*") if p.suffix in SOURCES)
    objects = compile_all([merged], out / "sketch", props, out / "sketch")
    objects += compile_all(sources[1:], out / "sketch", props, sketch)
    archive = out / "core.a"
    archive.unlink(missing_ok=True)
    for obj in compile_all(sorted(p for p in core.rglob("*") if p.suffix in SOURCES), out / "core", props, core):
        run("recipe.ar.pattern", props, object_file=str(obj))
    run("recipe.c.combine.pattern", props, object_files=" ".join(f'"{o}"' for o in objects))
    run("recipe.objcopy.hex.pattern", props)
    sizes = run("recipe.size.pattern", props)
    flash = sum(int(n) for n in re.findall(props["recipe.size.regex"], sizes, re.M))
    ram = sum(int(n) for n in re.findall(props["recipe.size.regex.data"], sizes, re.M))
    return {"elf": str(out / f"{name}.elf"), "flash_bytes": flash, "ram_bytes": ram}


def main() -> int:
    """Command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sketch", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--board", default="uno")
    args = parser.parse_args()
    try:
        print(build(args.sketch, args.out, args.board))
    except (RuntimeError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
