// Behavioural model of six HX711 bridge ADCs on simavr GPIO pins, for the firmware-in-the-loop tests.
//
// Model (from the HX711 datasheet), with the imperfections of real chips:
//  - each chip runs on its own oscillator: its own conversion period (rate × (1 + spread), spread up to a
//    few %) and phase, so the six drift apart; when a conversion is done it latches the value and pulls
//    DOUT low; one that completes while the last is unread replaces it (counted as overwritten), one that
//    completes in the middle of a read replaces the output register, so the rest of that read shifts out
//    the new value (a wrong reading, as a real chip can give; counted as skipped);
//  - every PD_SCK rising edge while data is ready shifts the next bit onto DOUT, MSB first, from whatever
//    edge comes first: a chip that becomes ready in the middle of a burst shifts out from there
//    (a misaligned read); the 25th edge pulls DOUT high;
//  - edges after the read, and edges while converting, count as gain-select pulses: the next conversion
//    is channel A gain 128 only if exactly 25 edges came since the last data-ready (26: channel B gain 32,
//    27: channel A gain 64, anything else: undefined); a value converted at another setting is wrong;
//  - PD_SCK high for more than 60 us powers every chip down: data is lost and DOUT stays high; after
//    PD_SCK returns low the chips restart, and the first conversion takes 4 periods (settling);
//  - line faults: a dead or disconnected chip leaves DOUT to the pull-up (stuck high); a shorted DOUT
//    reads low whatever the chip does (stuck low); a chip that reconnects restarts with settling.
// Every conversion goes to the conversion log ("time_us chip index value"), with the value it should
// have (the truth the tests compare frames with), and every value shifted out to the readout log.
#pragma once
#include <stdint.h>
#include <stdio.h>

#include <sim_avr.h>

#define HX711_CHIPS 6

typedef int32_t (*hx711_value_fn)(int chip, uint64_t conversion, void* param);

typedef struct hx711_chip_t {
    int dead, stuck_low, ready, bits, edges;  // edges: PD_SCK rising edges since the last data-ready
    int gain_ok;                              // the conversion running now is channel A, gain 128
    int32_t value;
    int level;                                 // what the chip drives on DOUT (a short to ground overrides it)
    uint64_t conversions, readouts, overwritten, skipped, overclocked, wrong_gain, busy_edges;
    avr_cycle_count_t period, phase;
} hx711_chip_t;

typedef struct hx711_bank_t {
    avr_t* avr;
    avr_irq_t* dout[HX711_CHIPS];
    double rate_hz;
    hx711_value_fn value_fn;
    void* value_param;
    FILE* readout_log;     // "time_us chip value" for every value shifted out completely
    FILE* conversion_log;  // "time_us chip index value" for every conversion, the value it should have
    int sck_high;
    avr_cycle_count_t sck_rise, max_high_cycles;
    uint64_t pulses, powerdowns;
    int powered_down;
    hx711_chip_t chip[HX711_CHIPS];
} hx711_bank_t;

// Connects the bank: DOUT on PORTD pins 2..7, PD_SCK on PORTB pin 0; starts conversions. Chip c's rate is
// rate_hz × (1 + spread[c]) (spread NULL: all at rate_hz) and its first conversion comes at phase_us[c]
// (NULL: staggered by 150 us).
void hx711_init(hx711_bank_t* bank, avr_t* avr, double rate_hz, const double* spread, const double* phase_us,
                hx711_value_fn fn, void* param);

// Re-registers the conversion timers (simavr's reset clears cycle timers).
void hx711_restart(hx711_bank_t* bank);

// Line faults: a chip that stops answering (DOUT stuck high; dead = 0 reconnects it, with settling).
void hx711_set_dead(hx711_bank_t* bank, int chip, int dead);

// Line faults: DOUT shorted low (stuck = 1) or released (0).
void hx711_set_stuck_low(hx711_bank_t* bank, int chip, int stuck);

// Longest PD_SCK high time seen so far, in microseconds.
double hx711_max_high_us(const hx711_bank_t* bank);
