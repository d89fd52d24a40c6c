// ShapeSense patch firmware: samples six bridges and streams framed readings (firmware/PROTOCOL.md).
// No heap, fixed buffers, watchdog on, and loop() never waits: it polls and returns.
#include <Arduino.h>
#include <avr/interrupt.h>
#include <avr/pgmspace.h>
#include <avr/wdt.h>
#include <string.h>

#include "analog_bank.h"
#include "build_id.h"
#include "hx711_bank.h"
#include "protocol/codec.h"
#include "settings.h"


using namespace protocol;

static const uint8_t FIRMWARE_VERSION[3] = {0, 1, 0};
static const uint32_t RATE_WINDOW_US = 1000000UL;      // sample rate measured over at least this long
static const uint32_t DEFAULT_HX711_PERIOD_US = 100000;  // the slower RATE (10/s) until measured

// Why the board reset (MCUSR bits: 0x01 power-on, 0x02 reset pin, 0x04 brown-out, 0x08 watchdog), saved in
// .init3 before anything else runs. Behind a bootloader MCUSR reads 0: Optiboot clears it. Optiboot 4.6
// and later hand its value over in r2 (their version word is at the end of flash); the Uno's Optiboot 4.4
// (Debian's optiboot_atmega328.hex) keeps nothing, so then SRAM tells: a power-on leaves no marker in
// .noinit, a reset keeps it, and our own watchdog's interrupt (one period before its reset) marks that.
static uint8_t reset_cause __attribute__((section(".noinit")));
static uint32_t sram_marker __attribute__((section(".noinit")));
static uint8_t watchdog_marker __attribute__((section(".noinit")));
static const uint32_t SRAM_KEPT = 0x5A17C0DEUL;
static const uint8_t WATCHDOG_FIRED = 0xA5;
static const uint16_t BOOTLOADER_VERSION_ADDRESS = 0x7FFE;  // Optiboot's version word (erased: 0xFFFF)
static const uint16_t OPTIBOOT_HANDS_OVER_R2 = 0x0406;      // major 4, minor 6

extern "C" void save_reset_cause() __attribute__((naked, used, section(".init3")));
extern "C" void save_reset_cause() {
    uint8_t handed_over;
    asm volatile("mov %0, r2" : "=r"(handed_over));
    uint8_t cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
    uint16_t bootloader = pgm_read_word(BOOTLOADER_VERSION_ADDRESS);
    if (!cause && bootloader != 0xFFFF && bootloader >= OPTIBOOT_HANDS_OVER_R2) cause = handed_over & 0x0F;
    if (!cause) {
        cause = sram_marker != SRAM_KEPT ? _BV(PORF) : watchdog_marker == WATCHDOG_FIRED ? _BV(WDRF) : _BV(EXTRF);
    }
    sram_marker = SRAM_KEPT;
    watchdog_marker = 0;
    reset_cause = cause;
}

// The watchdog runs in interrupt-and-reset mode: a stall first marks itself here, then resets.
ISR(WDT_vect) { watchdog_marker = WATCHDOG_FIRED; }

static settings::Settings config;
static FrameReceiver receiver;
static bool streaming = false;
static uint16_t sequence = 0;
static int32_t readings[CHANNELS];
static uint32_t last_fresh_us[CHANNELS];
static int32_t good_readings[CHANNELS];  // the last reading of each channel that was used
static uint8_t timeout_mask = 0;         // chips silent too long (DOUT stuck high)
static uint8_t stuck_mask = 0;           // chips whose DOUT did not rise after a read (stuck low)
static uint8_t disturbed_mask = 0;       // chips clocked while not ready: their next value is dropped
static uint32_t last_emit_us = 0;

// Each chip's conversions, from its DOUT falling edges (a conversion done while it was not ready): when the
// last was (`edge_us`, moved on by its period while it stays ready unread) and its period (the smallest
// gap between edges: a gap of two periods is an unread conversion in between). A burst never starts when a
// chip's next conversion is due within it (`conversion_due_in_burst`): a conversion that completes under
// PD_SCK pulses replaces the output register mid-read, a wrong value.
static uint32_t edge_us[CHANNELS];        // the earliest it can have been: the look before the one that saw it
static uint16_t edge_span_us[CHANNELS];   // and how much later it can have been (the time between the looks)
static uint16_t chip_period_4us[CHANNELS];  // in 4 us (micros()'s step; 100 ms fits); 0: not measured yet
static uint32_t last_look_us = 0;          // when DOUT was last read (the end of a burst counts: all went high)
static uint8_t was_ready = 0x3F;  // DOUT low at the last look (all, until seen otherwise)
static const uint32_t BURST_GUARD_US = 300;  // a burst (25 pulses, ~70 us with the UART's interrupts) and margin
static const uint32_t EDGE_SLACK_US = 100;   // timing slack beyond the looks' own uncertainty

// Measured frame rate: frames latched over a window of at least RATE_WINDOW_US.
static uint32_t window_start_us = 0, window_last_us = 0;
static uint16_t window_frames = 0;
static uint16_t rate_centihz = 0;
static uint32_t period_us = DEFAULT_HX711_PERIOD_US;

// Replies wait in this queue while the UART is busy; they take priority over samples. Commands are read
// only while the queue has room for the largest reply, so a burst of commands (40 PINGs back to back) is
// answered in full: the rest waits in the UART receive buffer (SERIAL_RX_BUFFER_SIZE, 256 in the Makefile).
static const uint8_t REPLY_QUEUE_BYTES = 128;
static const uint8_t LARGEST_REPLY_BYTES = 40;  // MSG_HELLO encoded (33 bytes), with margin
static uint8_t replies[REPLY_QUEUE_BYTES];
static uint8_t reply_start = 0, reply_length = 0;  // a ring: reply_length bytes from reply_start

static void queue_reply(const uint8_t* frame, uint8_t n) {
    if (n > REPLY_QUEUE_BYTES - reply_length) return;  // cannot happen: poll_serial() keeps room for one
    for (uint8_t i = 0; i < n; ++i) {
        replies[static_cast<uint8_t>((reply_start + reply_length + i) % REPLY_QUEUE_BYTES)] = frame[i];
    }
    reply_length = static_cast<uint8_t>(reply_length + n);
}

static void flush_reply() {
    while (reply_length && Serial.availableForWrite() > 0) {
        uint8_t room = static_cast<uint8_t>(Serial.availableForWrite());
        uint8_t run = static_cast<uint8_t>(REPLY_QUEUE_BYTES - reply_start);  // contiguous bytes from the start
        uint8_t n = reply_length < run ? reply_length : run;
        if (n > room) n = room;
        Serial.write(replies + reply_start, n);
        reply_start = static_cast<uint8_t>((reply_start + n) % REPLY_QUEUE_BYTES);
        reply_length = static_cast<uint8_t>(reply_length - n);
    }
}

static void send_hello() {
    HelloFields h{};
    memcpy(h.firmware_version, FIRMWARE_VERSION, 3);
    h.build_id = BUILD_ID;
    h.backend = config.backend;
    h.sample_rate_centihz = rate_centihz;
    h.streaming = streaming;
    h.reset_cause = reset_cause;
    memcpy(h.patch_id, config.patch_id, PATCH_ID_BYTES);
    uint8_t frame[MAX_ENCODED_BYTES];
    queue_reply(frame, encode_hello(h, frame));
}

static void send_ack(uint8_t command) {
    uint8_t frame[MAX_ENCODED_BYTES];
    queue_reply(frame, encode_ack(command, frame));
}

static void send_error(uint8_t code, uint8_t command) {
    uint8_t frame[MAX_ENCODED_BYTES];
    queue_reply(frame, encode_error(code, command, frame));
}

static void reset_rate_meter() {
    window_frames = 0;
    rate_centihz = 0;
    period_us = config.backend == BACKEND_HX711 ? DEFAULT_HX711_PERIOD_US : 1000000UL / config.analog_rate_hz;
}

static void select_backend() {
    if (config.backend == BACKEND_ANALOG) {
        analog::begin(config.analog_oversampling);
    } else {
        analog::end();
    }
    timeout_mask = stuck_mask = disturbed_mask = 0;
    was_ready = 0x3F;  // unknown: a chip ready now may have been so for long, so its first fall is its first edge
    uint32_t now = micros();
    for (uint8_t c = 0; c < CHANNELS; ++c) last_fresh_us[c] = now, edge_us[c] = 0, chip_period_4us[c] = 0;
    last_look_us = now;
    last_emit_us = now;
    reset_rate_meter();
}

static void handle_command(const Command& command) {
    uint8_t error = validate_command(command);
    if (error) {
        send_error(error, command.type);
        return;
    }
    switch (command.type) {
        case CMD_HELLO:
            send_hello();
            break;
        case CMD_START:
            streaming = true;
            send_ack(command.type);
            break;
        case CMD_STOP:
            streaming = false;
            send_ack(command.type);
            break;
        case CMD_SET_PATCH_ID:
            memset(config.patch_id, 0, PATCH_ID_BYTES);
            memcpy(config.patch_id, command.payload, command.length);
            settings::store(config);  // staged: written to EEPROM in the background by settings::poll()
            send_ack(command.type);
            break;
        case CMD_SET_ANALOG_RATE:
        {
            const uint8_t* rate = command.payload + CMD_SET_ANALOG_RATE_RATE_HZ_OFFSET;
            config.analog_rate_hz = static_cast<uint16_t>(rate[0] | (rate[1] << 8));
            config.analog_oversampling = command.payload[CMD_SET_ANALOG_RATE_OVERSAMPLING_OFFSET];
        }
            if (config.backend == BACKEND_ANALOG) select_backend();
            settings::store(config);
            send_ack(command.type);
            break;
        case CMD_SET_BACKEND:
            config.backend = command.payload[CMD_SET_BACKEND_BACKEND_OFFSET];
            select_backend();
            settings::store(config);
            send_ack(command.type);
            break;
        case CMD_PING: {
            uint8_t frame[MAX_ENCODED_BYTES];
            queue_reply(frame, encode_pong(command.payload + CMD_PING_HOST_TIME_OFFSET, micros(), frame));
            break;
        }
    }
}

static void poll_serial() {
    // Bounded, so that a flood of input cannot starve sampling; and only while the reply queue has room
    // for one more reply: otherwise further input stays in the receive buffer until replies went out.
    for (uint8_t i = 0; i < 32 && REPLY_QUEUE_BYTES - reply_length >= LARGEST_REPLY_BYTES && Serial.available() > 0;
         ++i) {
        Received r = receiver.push(static_cast<uint8_t>(Serial.read()));
        if (r == Received::Frame) handle_command(receiver.frame());
        if (r == Received::Error) send_error(receiver.error(), 0xFF);
    }
}

static void measure_rate(uint32_t now) {
    if (window_frames == 0) window_start_us = now;
    window_last_us = now;
    if (window_frames < 0xFFFF) ++window_frames;
    uint32_t span = window_last_us - window_start_us;
    if (span >= RATE_WINDOW_US && window_frames > 1) {
        uint32_t intervals = window_frames - 1;
        period_us = span / intervals;
        rate_centihz = static_cast<uint16_t>((intervals * 100000000ULL) / span);
        window_frames = 1;
        window_start_us = now;
    }
}

static void emit_sample(uint32_t latched_us, uint8_t fresh, uint8_t saturated) {
    measure_rate(latched_us);
    if (!streaming) return;
    SampleFields s;
    s.sequence = sequence++;
    s.mcu_time_us = latched_us;
    memcpy(s.readings, readings, sizeof readings);
    s.fresh_mask = fresh;
    s.timeout_mask = static_cast<uint8_t>(timeout_mask | stuck_mask);  // stuck low: both bits (PROTOCOL.md)
    s.saturated_mask = static_cast<uint8_t>(saturated | stuck_mask);
    uint8_t frame[MAX_ENCODED_BYTES];
    uint8_t n = encode_sample(s, frame);
    // Never wait for the UART: a sample that does not fit is dropped, and the host sees the gap.
    if (!reply_length && Serial.availableForWrite() >= n) Serial.write(frame, n);
}

static void update_timeouts(uint32_t now) {
    uint32_t limit = period_us * CHANNEL_TIMEOUT_PERIODS;
    for (uint8_t c = 0; c < CHANNELS; ++c) {
        if (now - last_fresh_us[c] > limit) timeout_mask |= static_cast<uint8_t>(1 << c);
    }
}

// Notes the chips whose DOUT fell since the last look: a conversion done, and the gap since the one before.
static void note_edges(uint8_t ready, uint32_t now) {
    uint8_t fell = static_cast<uint8_t>(ready & ~was_ready);
    was_ready = ready;
    uint32_t earliest = last_look_us;  // the conversion was done after the last look that saw DOUT high
    last_look_us = now;
    uint32_t span = now - earliest;
    for (uint8_t c = 0; c < CHANNELS; ++c) {
        if (!(fell & (1 << c))) continue;
        uint32_t gap = (earliest - edge_us[c]) / 4;
        uint16_t period = chip_period_4us[c];
        if (edge_us[c] != 0 && gap < 0xFFFF && (period == 0 || gap < period - period / 8u)) {
            chip_period_4us[c] = static_cast<uint16_t>(gap);  // the first gap, or a smaller one (a larger held two)
        } else if (period != 0 && gap < period + period / 8u) {
            chip_period_4us[c] = static_cast<uint16_t>(period - period / 8u + gap / 8u);  // one period: its drift
        }
        edge_us[c] = earliest;
        edge_span_us[c] = static_cast<uint16_t>(span < 0xFFFF ? span : 0xFFFF);
    }
}

// Whether a chip in `mask` will finish a conversion within the next burst (then wait for it to be done).
static bool conversion_due_in_burst(uint8_t mask, uint32_t now) {
    for (uint8_t c = 0; c < CHANNELS; ++c) {
        uint32_t period = 4UL * chip_period_4us[c];
        if (!(mask & (1 << c)) || period == 0) continue;
        while (now - edge_us[c] >= period + edge_span_us[c] + EDGE_SLACK_US) edge_us[c] += period;  // done unread
        uint32_t since = now - edge_us[c];
        if (since + BURST_GUARD_US >= period) return true;  // due within the burst, or just now
    }
    return false;
}

// The six chips run on their own oscillators and share PD_SCK, so every burst clocks all of them: a burst
// starts only when every chip that is not known to be faulty is ready (DOUT low), and each of those gets
// exactly 25 pulses. The frame rate follows the slowest healthy chip; a faster chip's newest conversion
// is the one read. A chip silent for CHANNEL_TIMEOUT_PERIODS periods (DOUT stuck high: dead or absent) is
// no longer waited for; a chip whose DOUT stays low after the 25th pulse is stuck low. Either kind of chip
// still sees the other chips' bursts, maybe while converting (a wrong gain select), so its first value
// after it comes back is read and dropped (`disturbed_mask`) and the next one is used.
static void poll_hx711() {
    uint32_t now = micros();
    update_timeouts(now);
    uint8_t ready = hx711::ready_mask();
    uint8_t released = static_cast<uint8_t>(stuck_mask & ~ready);  // DOUT high again: no longer shorted
    if (released) {
        stuck_mask &= static_cast<uint8_t>(~released);
        disturbed_mask |= released;
        for (uint8_t c = 0; c < CHANNELS; ++c) {
            if (released & (1 << c)) last_fresh_us[c] = now;
        }
        timeout_mask &= static_cast<uint8_t>(~released);
    }
    note_edges(ready, now);
    uint8_t expected = static_cast<uint8_t>(0x3F & ~timeout_mask & ~stuck_mask);
    if ((ready & expected) != expected) return;  // wait; update_timeouts() gives up on a chip that never comes
    if (conversion_due_in_burst(ready & expected, now)) return;  // its new value first, then the burst
    if (!expected && !(ready & ~stuck_mask)) {
        // No chip answers at all: still report, once per period, so the host sees timeouts, not a hang.
        if (now - last_emit_us >= period_us) {
            last_emit_us = now;
            emit_sample(now, 0, 0);
        }
        return;
    }
    uint32_t burst_us = micros();
    uint8_t still_low = static_cast<uint8_t>(hx711::read(ready, readings) & ready);
    now = micros();
    was_ready = still_low;  // DOUT rose after the 25th pulse: the next fall is the next conversion,
    last_look_us = burst_us;  // done after the burst began (the read's decoding takes ~90 us after it)
    disturbed_mask |= static_cast<uint8_t>(0x3F & ~ready);  // clocked while not ready
    // DOUT low after the 25th pulse: shorted (it read all zeros), or the chip finished its next conversion
    // within the microsecond since; either way that value is not used, and only the first is a fault.
    uint8_t zero = 0;
    for (uint8_t c = 0; c < CHANNELS; ++c) {
        if (readings[c] == 0) zero |= static_cast<uint8_t>(1 << c);
    }
    uint8_t was_stuck = stuck_mask;
    stuck_mask = static_cast<uint8_t>(still_low & (stuck_mask | zero));
    uint8_t clean = static_cast<uint8_t>(ready & ~still_low);  // DOUT rose after the 25th pulse
    uint8_t fresh = static_cast<uint8_t>(clean & ~disturbed_mask & ~was_stuck);
    disturbed_mask = static_cast<uint8_t>((disturbed_mask & ~clean) | (clean & was_stuck));
    uint8_t saturated = 0;
    for (uint8_t c = 0; c < CHANNELS; ++c) {
        if (!((ready & ~stuck_mask) & (1 << c))) continue;
        last_fresh_us[c] = now;  // the chip answers
        if (readings[c] == ADC_MAX_COUNTS || readings[c] == ADC_MIN_COUNTS) saturated |= static_cast<uint8_t>(1 << c);
    }
    for (uint8_t c = 0; c < CHANNELS; ++c) {  // what is not fresh repeats the last good reading
        if ((ready & ~fresh) & (1 << c)) readings[c] = good_readings[c];
        if (fresh & (1 << c)) good_readings[c] = readings[c];
    }
    timeout_mask &= static_cast<uint8_t>(~(ready & ~stuck_mask));
    last_emit_us = now;
    emit_sample(now, fresh, static_cast<uint8_t>(saturated & fresh));
}

static void poll_analog() {
    uint32_t now = micros();
    uint32_t period = 1000000UL / config.analog_rate_hz;
    if (now - last_emit_us < period) return;
    // Keep the exact cadence; after a stall longer than a period, restart it from now.
    last_emit_us = (now - last_emit_us < 2 * period) ? last_emit_us + period : now;
    uint8_t saturated = 0;
    uint8_t fresh = analog::collect(readings, saturated);
    emit_sample(now, fresh, saturated);
}

void setup() {
    wdt_enable(WDTO_250MS);
    WDTCSR |= _BV(WDIE);  // interrupt first (WDT_vect), then reset at the next timeout
    settings::load(config);
    hx711::begin();
    Serial.begin(BAUD_RATE);
    select_backend();
    send_hello();
}

void loop() {
    wdt_reset();
    if (!(WDTCSR & _BV(WDIE))) {  // the interrupt fired, yet the loop runs again: no reset came; re-arm
        watchdog_marker = 0;
        WDTCSR |= _BV(WDIE);
    }
    flush_reply();
    poll_serial();
    settings::poll();  // one EEPROM byte when the EEPROM is ready (3.3 ms a byte); never waits
    if (config.backend == BACKEND_HX711) {
        poll_hx711();
    } else {
        poll_analog();
    }
}
