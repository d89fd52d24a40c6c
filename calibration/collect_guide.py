"""What the technician sees while collecting: progress toward the target, what to bend next, when to stop.

On a terminal (tqdm): a bar line (distinct samples toward `--samples`), a status line under it (rejections,
the cells still wanted, cut to the terminal's width), and every message (the guidance in full, prompts) on
lines of its own above them, wrapped to the width: the guidance every 50 samples. Off a terminal the bar
and the status line are quiet and the messages remain. The cell names are explained once, at the start.
"""

from __future__ import annotations

import shutil
import sys
import textwrap

from shapesense.calibration.coverage import LEVELS, Coverage, cell_name

EXPLAINED = (
    "what to bend: the six families counted are bend long and bend short (along the patch's long or short"
    " side), diagonal, twist (opposite corners up and down), corner (one corner lifted) and multi corner (two"
    f" or more); L1..L{LEVELS} is how far, L{LEVELS} the tightest bend the gauges read (about R 45 mm). Fold a"
    " strip of the patch over and bend it two ways at once too, at every level: the model serves those"
    " shapes as well, though they are not told apart from the others and not counted. Hold each bend still"
    " for a second before letting go: only frames of a patch held still are labelled (the others are"
    " rejected as `motion`)."
)
MILD_LEVEL = 2  # nine shapes in ten at or below this level: ask for larger bends
GUIDANCE_EVERY = 50  # distinct samples between full guidance lines


def width() -> int:
    """The terminal's width in columns (80 off a terminal)."""
    return max(40, shutil.get_terminal_size((80, 24)).columns)


class Guide:
    """Collection progress and stop rule: the target of distinct samples, once every coverage cell holds
    per_cell (the verdict's --min-cell-samples), else `limit` (a session resumed at or past it gets half a
    target more, already: its distinct samples)."""

    def __init__(self, target: int, limit: int | None = None, per_cell: int | None = None, already: int = 0):
        from tqdm import tqdm

        self.target, self.coverage, self.seen = target, Coverage(target, per_cell=per_cell), 0
        self.limit = max(limit or 2 * target, target)
        if already >= self.limit:  # resumed after a FAIL for cells still wanted: half a target more to fill them
            self.limit = already + target // 2
        self.past_target = False
        self.counted = 0  # distinct samples taken into the coverage
        self.bar = tqdm(
            total=target,
            desc="distinct samples",
            unit="",
            file=sys.stderr,
            disable=None,
            leave=True,
            dynamic_ncols=True,
        )
        kw = {"file": sys.stderr, "disable": self.bar.disable, "leave": False, "dynamic_ncols": True}
        self.line = tqdm(total=0, position=1, bar_format="{desc}", **kw)
        self.say(EXPLAINED)

    def say(self, text: str) -> None:
        """A message on lines of its own, above the bar, wrapped to the terminal (one write)."""
        self.bar.write("\n".join(textwrap.wrap(text, width() - 1, subsequent_indent="  ")), file=sys.stderr)

    def enough(self, session) -> bool:
        """Whether collection may stop: the target reached with every cell covered, or the limit reached."""
        self(session)
        if self.counted < self.target:
            return False
        if not self.coverage.missing() or self.counted >= self.limit:
            return True
        if not self.past_target:
            self.past_target = True
            self.say(
                f"{self.counted} distinct samples, the target, but {self.coverage.guidance(limit=10)}: collecting on"
                f" up to {self.limit} (Ctrl-C stops here and goes on with what was collected)"
            )
            self.bar.total = self.limit
            self.bar.refresh()
        return False

    def __call__(self, session) -> None:
        """Takes the session's new samples into the coverage, the bar and the status line."""
        for points in session.points[self.seen :]:
            self.coverage.add(points)
        self.seen = len(session.points)
        beyond = set(session.beyond_range()) - self.coverage.beyond
        if beyond:
            self.coverage.beyond |= beyond
            self.say(
                f"{', '.join(cell_name(*c) for c in sorted(beyond))}: this patch's gauges read at the ADC's limit"
                " (saturated) in nearly every frame of it, so it is beyond the range this patch senses and is not"
                " asked for any more; the daemon serves such shapes flagged `saturated`"
            )
        before, self.counted = self.counted, session.distinct
        if self.counted <= before:
            return
        self.bar.update(min(self.counted - before, max(0, self.bar.total - self.bar.n)))
        self.line.set_description_str(self.status(session)[: width() - 1])
        if self.counted // GUIDANCE_EVERY > before // GUIDANCE_EVERY:
            self.say(f"{self.counted}/{self.target} distinct samples; {self.status(session, limit=10)}")

    def status(self, session, limit: int = 3) -> str:
        """Rejections by reason, a request for larger bends when the session is mild, and the cells still wanted."""
        rejected = ", ".join(f"{k} {v}" for k, v in session.rejected.items() if v) or "none"
        return f"rejected: {rejected}; {self.mild()}{self.coverage.guidance(limit=limit)}"

    def mild(self) -> str:
        """'bend further …' when nine in ten bent shapes so far are at MILD_LEVEL or below (a mild session)."""
        levels = [lv for (family, lv), n in self.coverage.counts.items() if family != "flat" for _ in range(n)]
        if len(levels) < 20 or sorted(levels)[int(0.9 * len(levels))] > MILD_LEVEL:
            return ""
        return f"bend further: nearly every shape so far is L{MILD_LEVEL} or less; "

    def close(self) -> None:
        """Ends the bar and the status line."""
        self.line.close()
        self.bar.close()
