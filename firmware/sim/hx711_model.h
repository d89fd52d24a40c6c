// Behavioural model of six HX711 bridge ADCs on simavr GPIO pins, for the firmware-in-the-loop tests.
//
// Model (from the HX711 datasheet):
//  - each chip converts every 1/rate s (its own phase); when done it latches the value and pulls DOUT low;
//  - a new conversion that completes while the last one is unread replaces it (counted as overwritten);
//    one that completes while the chip is being read is skipped;
//  - each PD_SCK rising edge shifts the next bit onto DOUT, MSB first; the 25th pulls DOUT high
//    (channel A, gain 128 next); a burst starts after PD_SCK was low 50 us, and a chip that was not
//    ready at its start ignores the burst's pulses;
//  - PD_SCK high for more than 60 us powers every chip down: data is lost and DOUT stays high; after
//    PD_SCK returns low the chips restart, and the first conversion takes 4 periods (settling);
//  - a dead chip never pulls DOUT low (the firmware's pull-up reads high).
#pragma once
#include <stdint.h>
#include <stdio.h>

#include <sim_avr.h>

#define HX711_CHIPS 6

typedef int32_t (*hx711_value_fn)(int chip, uint64_t conversion, void* param);

typedef struct hx711_bank_t {
    avr_t* avr;
    avr_irq_t* dout[HX711_CHIPS];
    double rate_hz;
    hx711_value_fn value_fn;
    void* value_param;
    FILE* readout_log;       // "time_us chip value" for every value shifted out completely
    int sck_high;
    avr_cycle_count_t sck_rise, sck_fall;
    avr_cycle_count_t max_high_cycles;
    uint64_t pulses, powerdowns;
    int powered_down;
    struct {
        int dead, ready, in_read, in_burst, bits;
        int32_t value;
        uint64_t conversions, readouts, overwritten, skipped;
        avr_cycle_count_t period, phase;
    } chip[HX711_CHIPS];
} hx711_bank_t;

// Connects the bank: DOUT on PORTD pins 2..7, PD_SCK on PORTB pin 0; starts conversions.
void hx711_init(hx711_bank_t* bank, avr_t* avr, double rate_hz, hx711_value_fn fn, void* param);

// Re-registers the conversion timers (simavr's reset clears cycle timers).
void hx711_restart(hx711_bank_t* bank);

// Makes a chip stop (dead = 1) or resume (dead = 0) answering.
void hx711_set_dead(hx711_bank_t* bank, int chip, int dead);

// Longest PD_SCK high time seen so far, in microseconds.
double hx711_max_high_us(const hx711_bank_t* bank);
