"""Health of each gauge channel, from its counts and the firmware's status masks (host/SOCKET_API.md, "health").

One state per channel, the first that applies, in this order (time to detect in brackets):

- `open`: the firmware timed the chip out (timeout bit): dead, unplugged, a broken lead [25 ms, the
  firmware's 2 periods];
- `intermittent`: 2 or more open spells in the last 5 s; it stays until 5 s pass without one [the second];
- `saturated`: at the ADC's limit (a short) for 0.1 s after jumping there from further than any motion
  carries a reading in a frame (4× the channel's largest step over the last 5 s, and 200 000 counts);
  else for 0.5 s while every other channel is within 150 000 counts of its tare (the patch near flat:
  nothing should clip), or for 3 s while two other channels moved by more than 20 σ over the last 0.5 s.
  A strong bend clips a gauge too, but it gets there in steps: on the twin's array c (offsets of up to
  4·10⁶ counts) for up to 2.2 s in 10 minutes, reaching the limit from 300–24 000 counts below it, with
  the others at least 410 000 counts from their tares [0.1 s after a jump, 0.5 s near flat, else 3 s];
- `stuck`: the same count for 0.5 s while another channel changed (a latched bridge, a frozen chip) [0.5 s];
  or, over 3 s, a range within 10 σ of its noise while two others moved by more than 200 σ, when it had
  itself moved that much within the last 30 s (a lost bond: a gauge that followed the patch and stopped;
  without that memory a patch held flat and then bent one way, which barely strains one gauge, was
  flagged) [3 s];
- `noisy`: its noise over the last 0.5 s above 6× its commissioning noise plus 5 % of its median
  frame-to-frame step, and 4× the others' ratio (the median over the channels whose reading changes: a held
  one, open or latched, reads no noise at all) [0.3–0.85 s]. The step term is for the HX711s' own
  clocks: each converts at its own moment within the frame, and a chip slower than the frames repeats
  a reading now and then, so a moving channel carries timing noise that grows with its step (on the
  twin's arrays a, c and d in motion: at most a quarter of this limit; a quarter of the step, the
  earlier term, hid a 3 000-count burst on a fast-moving channel for over a second);
- `drifting`: with the patch at rest (every other channel within 5 000 counts of its tare over 0.5 s),
  this one more than 20 000 counts from its tare [0.5 s at rest];
- `ok`: none of these.

Noise is the robust standard deviation of the fourth difference over the window (median |Δ⁴| / 0.6745 / √70):
white noise passes it at full size while the patch's motion, smooth at 80 frames/s, leaves tens of counts
(a 2·10⁶-count bend once a second: about 10; at 1.5 Hz: about 50; the `noisy` limit is 6 σ, 900 counts).
Limits come from the patch's commissioning noise (the model card's `noise_counts`) where it exists, else
`DEFAULT_NOISE_COUNTS`. The checks run on the newest frame of each batch; the window checks (noise, rest,
movement) every 0.1 s, the lost-bond check every 0.5 s. Its cost per frame is measured by
`shapesense bench --only gauge_health` (host/README.md).
"""

from __future__ import annotations

import collections

import numpy as np

CHANNELS = 6
STATES = ("ok", "open", "intermittent", "saturated", "stuck", "noisy", "drifting")
DEFAULT_NOISE_COUNTS = 150.0  # counts rms: an HX711 at 80/s reads about 50; the twin's arrays 60-180
RATE_HZ = 80.0
WINDOW_S = 0.5
LONG_WINDOW_S = 5.0
NOISY_FACTOR, NOISY_RELATIVE, NOISY_STEP_FRACTION = 6.0, 4.0, 0.05
REST_BAND_COUNTS, DRIFT_LIMIT_COUNTS = 5_000.0, 20_000.0
LOST_WINDOW_S, LOST_RANGE_SIGMAS, MOVED_SIGMAS = 3.0, 10.0, 200.0
LOST_MEMORY_S = 30.0  # a lost bond is a gauge that moved (200 σ over 3 s) within this long and stopped
SATURATED_HOLD_S, SATURATED_MOVED_SIGMAS = 3.0, 20.0
SATURATED_FLAT_S, FLAT_COUNTS = 0.5, 150_000.0
SATURATED_JUMP_S, JUMP_STEPS, JUMP_FLOOR_COUNTS = 0.1, 4.0, 200_000.0
WINDOW_CHECK_S = 0.1
LOST_CHECK_S = 0.5


def fourth_difference_noise(window: np.ndarray) -> np.ndarray:
    """Robust white-noise σ per channel of a window of counts (N, C), N >= 5: (C,)."""
    d4 = np.diff(np.asarray(window, np.float64), n=4, axis=0)
    return np.median(np.abs(d4), axis=0) / 0.6745 / np.sqrt(70.0)


class GaugeHealth:
    """Per-channel health over the recent frames; `update` once per batch, `states` the current ones."""

    def __init__(self, noise_counts: np.ndarray | None = None, tare: np.ndarray | None = None):
        self.set_limits(noise_counts, tare)
        self.reset()

    def reset(self) -> None:
        """Forgets the history (a new connection)."""
        self._size = int(LONG_WINDOW_S * RATE_HZ)
        self._ring = np.zeros((self._size, CHANNELS))  # the last 5 s of counts, oldest overwritten
        self._ring_times = np.zeros(self._size)
        self._count = 0  # frames seen since the reset
        self._saturated_since = np.full(CHANNELS, np.inf)
        self._jumped = np.zeros(CHANNELS, bool)  # the clip spell began with a jump no motion makes (a short)
        self._open_starts: list[collections.deque[float]] = [collections.deque() for _ in range(CHANNELS)]
        self._was_open = np.zeros(CHANNELS, bool)
        self._last_change = np.full(CHANNELS, -np.inf)
        self._window_states = ["ok"] * CHANNELS
        self._lost = np.zeros(CHANNELS, bool)  # the lost-bond check's verdict, refreshed every 0.5 s
        self._moved = np.zeros(CHANNELS, bool)  # channels that moved by more than 20 σ in the last 0.5 s
        self._last_big_move = np.full(CHANNELS, -np.inf)  # when each last spanned 200 σ over the lost window
        self._next_window_check = self._next_lost_check = -np.inf
        self.states = ["ok"] * CHANNELS

    def set_limits(self, noise_counts: np.ndarray | None, tare: np.ndarray | None) -> None:
        """New limits (a model or a tare changed): the patch's noise per channel, its tare."""
        self.noise = (
            np.full(CHANNELS, DEFAULT_NOISE_COUNTS) if noise_counts is None else np.asarray(noise_counts, float)
        )
        self.tare = None if tare is None else np.asarray(tare, np.float64)

    def _history(self, frames: int) -> tuple[np.ndarray, np.ndarray]:
        """The last `frames` counts (frames, 6) and their times, oldest first."""
        index = (self._count - frames + np.arange(frames)) % self._size
        return self._ring[index], self._ring_times[index]

    def update(self, counts: np.ndarray, timeout_masks: list[int], saturated_masks: list[int], now: float) -> list[str]:
        """Adds a batch (counts (B, 6), masks (B,)) that arrived at host time `now`; returns the states."""
        bits = np.arange(CHANNELS)
        for row, timeout, saturated in zip(np.asarray(counts, np.float64), timeout_masks, saturated_masks, strict=True):
            if self._count:
                self._last_change[row != self._ring[(self._count - 1) % self._size]] = now
            else:
                self._last_change[:] = now
            self._ring[self._count % self._size] = row
            self._ring_times[self._count % self._size] = now
            self._count += 1
            is_saturated = (saturated >> bits & 1).astype(bool)
            for c in np.flatnonzero(is_saturated & ~np.isfinite(self._saturated_since)):
                self._jumped[c] = self._jumped_onto_the_rail(c)
            self._jumped[~is_saturated] = False
            self._last_change[is_saturated] = now  # a clipped reading is constant too: that is `saturated`
            self._saturated_since[~is_saturated] = np.inf
            self._saturated_since[is_saturated] = np.minimum(self._saturated_since[is_saturated], now)
            is_open = (timeout >> bits & 1).astype(bool)
            if timeout:
                for c in np.flatnonzero(is_open & ~self._was_open):
                    self._open_starts[c].append(now)
            self._was_open = is_open
        for starts in self._open_starts:
            while starts and now - starts[0] > LONG_WINDOW_S:
                starts.popleft()
        if now >= self._next_window_check:
            self._window_states = self._window_checks(now)
            self._next_window_check = now + WINDOW_CHECK_S
        changed_lately = now - self._last_change <= WINDOW_S  # (6,)
        self.states = [self._state(c, now, changed_lately) for c in range(CHANNELS)]
        return self.states

    def _state(self, c: int, now: float, changed_lately: np.ndarray) -> str:
        """The first state that applies to channel c (the module's table)."""
        if self._was_open[c]:
            return "intermittent" if len(self._open_starts[c]) >= 2 else "open"
        if len(self._open_starts[c]) >= 2:
            return "intermittent"
        clipped_s = now - self._saturated_since[c]
        if clipped_s >= SATURATED_JUMP_S and self._jumped[c]:
            return "saturated"
        if clipped_s >= SATURATED_FLAT_S:
            if clipped_s >= SATURATED_HOLD_S and self._moved.sum() - self._moved[c] >= 2:
                return "saturated"
            latest = self._ring[(self._count - 1) % self._size]
            if self.tare is not None and (np.abs(np.delete(latest - self.tare, c)) < FLAT_COUNTS).all():
                return "saturated"
        if not changed_lately[c] and changed_lately.sum() > 0:
            return "stuck"
        return self._window_states[c]

    def _jumped_onto_the_rail(self, c: int) -> bool:
        """Whether channel c's newest reading, the first of a clip spell, jumped there from further than
        motion carries a reading in a frame: JUMP_STEPS × its largest step of the last 5 s, and at least
        JUMP_FLOOR_COUNTS. A bend reaches the limit within one step of it (the twin's array c: 300 counts
        to 24 000 from it in the frame before; steps up to 385 000 counts); a short jumps from anywhere."""
        frames = min(self._count, self._size)
        if frames < 3:
            return False
        history, _ = self._history(frames)  # the newest row is this frame's
        previous = history[:-1, c]
        largest_step = float(np.abs(np.diff(previous)).max())
        return abs(history[-1, c] - previous[-1]) > max(JUMP_STEPS * largest_step, JUMP_FLOOR_COUNTS)

    def _window_checks(self, now: float) -> list[str]:
        """stuck (lost bond), noisy and drifting from the recent windows of counts."""
        states = ["ok"] * CHANNELS
        short = int(WINDOW_S * RATE_HZ)
        if self._count < short:
            return states
        recent, _ = self._history(short)
        step = np.median(np.abs(np.diff(recent, axis=0)), axis=0)  # (6,) counts per frame
        noise = fourth_difference_noise(recent)  # (6,)
        self._moved = np.ptp(recent, axis=0) > SATURATED_MOVED_SIGMAS * np.maximum(self.noise, 1.0)
        ratio = noise / np.maximum(self.noise, 1.0)
        limit = NOISY_FACTOR * np.maximum(self.noise, 1.0) + NOISY_STEP_FRACTION * step  # (6,)
        live = np.ptp(recent, axis=0) > 0  # (6,) a channel whose reading is held (open, latched) is no reference
        for c in range(CHANNELS):
            others = np.delete(ratio, c)[np.delete(live, c)]
            reference = float(np.median(others)) if len(others) else 0.0
            if noise[c] > limit[c] and ratio[c] > NOISY_RELATIVE * reference:
                states[c] = "noisy"
        lost = int(LOST_WINDOW_S * RATE_HZ)
        if now >= self._next_lost_check:
            self._next_lost_check = now + LOST_CHECK_S
            self._lost[:] = False
            if self._count >= lost:
                window, times = self._history(lost)
                if now - times[0] <= LOST_WINDOW_S * 1.5:  # no long gap inside
                    spread = np.subtract(*np.percentile(window, [95, 5], axis=0))  # (6,)
                    sigmas = spread / np.maximum(self.noise, 1.0)
                    self._last_big_move[sigmas > MOVED_SIGMAS] = now
                    for c in range(CHANNELS):
                        moved = (np.delete(sigmas, c) > MOVED_SIGMAS).sum() >= 2
                        used_to_move = now - self._last_big_move[c] <= LOST_MEMORY_S
                        self._lost[c] = sigmas[c] < LOST_RANGE_SIGMAS and moved and used_to_move
        for c in np.flatnonzero(self._lost):
            states[c] = "stuck"
        if self.tare is not None:
            away = np.abs(recent - self.tare).max(axis=0)  # (6,)
            for c in range(CHANNELS):
                if away[c] > DRIFT_LIMIT_COUNTS and (np.delete(away, c) < REST_BAND_COUNTS).all():
                    states[c] = states[c] if states[c] != "ok" else "drifting"
        return states
