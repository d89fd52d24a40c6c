// HX711 bank model; see hx711_model.h.
#include "hx711_model.h"

#include <avr_ioport.h>
#include <sim_cycle_timers.h>
#include <sim_time.h>

#define POWERDOWN_US 60
#define SETTLING_PERIODS 4
#define READ_EDGES 25  // channel A, gain 128

typedef struct {
    hx711_bank_t* bank;
    int chip;
} chip_ref_t;
static chip_ref_t refs[HX711_CHIPS];

static void drive(hx711_bank_t* b, int c, int level) {
    b->chip[c].level = level;
    avr_raise_irq(b->dout[c], (level && !b->chip[c].stuck_low) ? 1 : 0);
}

static double now_us(avr_t* avr) { return avr_cycles_to_nsec(avr, avr->cycle) / 1000.0; }

// A value converted at the wrong input or gain: what the chip would really output is another number.
static int32_t wrong_setting(int32_t v) {
    int32_t w = (v / 4) ^ 0x2A5;
    return w & 0x800000 ? (w | ~0xFFFFFF) : (w & 0xFFFFFF);
}

static avr_cycle_count_t convert(avr_t* avr, avr_cycle_count_t when, void* param) {
    chip_ref_t* ref = param;
    hx711_bank_t* b = ref->bank;
    hx711_chip_t* chip = &b->chip[ref->chip];
    if (b->powered_down || chip->dead) return 0;  // restarted on power-up or reconnection
    int32_t truth = b->value_fn(ref->chip, chip->conversions, b->value_param);
    if (b->conversion_log) {
        fprintf(b->conversion_log, "%.3f %d %llu %d\n", now_us(avr), ref->chip, (unsigned long long)chip->conversions,
                truth);
    }
    chip->conversions++;
    if (chip->bits > 0) {  // in the middle of a read: the output register takes the new value, so the bits
        chip->skipped++;   // still to come are the new conversion's: the read is a mix of two (a wrong value)
        chip->value = truth;
        return when + chip->period;
    }
    if (chip->edges) {  // the edges since the last data-ready chose this conversion's input and gain
        if (chip->edges > READ_EDGES) chip->overclocked++;
        chip->gain_ok = chip->edges == READ_EDGES;
        chip->edges = 0;
    }
    if (!chip->gain_ok) chip->wrong_gain++;
    if (chip->ready) chip->overwritten++;
    chip->value = chip->gain_ok ? truth : wrong_setting(truth);
    chip->ready = 1;
    drive(b, ref->chip, 0);
    return when + chip->period;
}

static void reset_chip(hx711_bank_t* b, int c) {
    hx711_chip_t* chip = &b->chip[c];
    chip->ready = chip->bits = chip->edges = 0;
    chip->gain_ok = 1;  // power-on default: channel A, gain 128
    avr_raise_irq(b->dout[c], 0);  // an IRQ only propagates a change: after an AVR reset the pin reads 0
    drive(b, c, 1);
}

static void start_conversion(hx711_bank_t* b, int c, int settling) {
    avr_cycle_timer_cancel(b->avr, convert, &refs[c]);
    avr_cycle_count_t first = settling ? SETTLING_PERIODS * b->chip[c].period : b->chip[c].phase;
    avr_cycle_timer_register(b->avr, first ? first : 1, convert, &refs[c]);
}

static avr_cycle_count_t powerdown_check(avr_t* avr, avr_cycle_count_t when, void* param) {
    (void)avr;
    (void)when;
    hx711_bank_t* b = param;
    if (b->sck_high && !b->powered_down) {
        b->powered_down = 1;
        b->powerdowns++;
        for (int c = 0; c < HX711_CHIPS; ++c) {
            reset_chip(b, c);
            avr_cycle_timer_cancel(b->avr, convert, &refs[c]);
        }
    }
    return 0;
}

static void rising_edge(hx711_bank_t* b, int c) {
    hx711_chip_t* chip = &b->chip[c];
    if (chip->dead) return;
    chip->edges++;
    if (!chip->ready) {  // after the read, or converting: a gain-select edge, nothing shifts
        chip->busy_edges++;
        return;
    }
    int k = ++chip->bits;
    if (k <= 24) {
        drive(b, c, (chip->value >> (24 - k)) & 1);
        if (k == 24) {
            chip->readouts++;
            if (b->readout_log) fprintf(b->readout_log, "%.3f %d %d\n", now_us(b->avr), c, chip->value);
        }
    } else {  // the 25th edge: DOUT high until the next conversion
        chip->ready = chip->bits = 0;
        drive(b, c, 1);
    }
}

static void sck_changed(avr_irq_t* irq, uint32_t value, void* param) {
    (void)irq;
    hx711_bank_t* b = param;
    avr_t* avr = b->avr;
    if (value && !b->sck_high) {
        b->sck_high = 1;
        b->sck_rise = avr->cycle;
        b->pulses++;
        avr_cycle_timer_register_usec(avr, POWERDOWN_US, powerdown_check, b);
        if (b->powered_down) return;
        for (int c = 0; c < HX711_CHIPS; ++c) rising_edge(b, c);
    } else if (!value && b->sck_high) {
        b->sck_high = 0;
        avr_cycle_timer_cancel(avr, powerdown_check, b);
        avr_cycle_count_t high = avr->cycle - b->sck_rise;
        if (high > b->max_high_cycles) b->max_high_cycles = high;
        if (b->powered_down) {
            b->powered_down = 0;
            for (int c = 0; c < HX711_CHIPS; ++c) {
                if (!b->chip[c].dead) start_conversion(b, c, 1);
            }
        }
    }
}

void hx711_init(hx711_bank_t* b, avr_t* avr, double rate_hz, const double* spread, const double* phase_us,
                hx711_value_fn fn, void* param) {
    b->avr = avr;
    b->rate_hz = rate_hz;
    b->value_fn = fn;
    b->value_param = param;
    for (int c = 0; c < HX711_CHIPS; ++c) {
        refs[c].bank = b;
        refs[c].chip = c;
        b->dout[c] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2 + c);
        double rate = rate_hz * (1.0 + (spread ? spread[c] : 0.0));
        b->chip[c].period = (avr_cycle_count_t)(avr->frequency / rate + 0.5);
        b->chip[c].phase = phase_us ? avr_usec_to_cycles(avr, (uint32_t)phase_us[c])
                                    : b->chip[c].period / 3 + avr_usec_to_cycles(avr, 150 * c);
        reset_chip(b, c);
    }
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0), sck_changed, b);
    for (int c = 0; c < HX711_CHIPS; ++c) start_conversion(b, c, 0);
}

void hx711_restart(hx711_bank_t* b) {
    b->sck_high = 0;
    b->powered_down = 0;
    for (int c = 0; c < HX711_CHIPS; ++c) {
        reset_chip(b, c);
        if (!b->chip[c].dead) start_conversion(b, c, 0);
    }
}

void hx711_set_dead(hx711_bank_t* b, int c, int dead) {
    if (dead == b->chip[c].dead) return;
    b->chip[c].dead = dead;
    reset_chip(b, c);  // disconnected: the pull-up; reconnected: a fresh power-up
    if (dead) {
        avr_cycle_timer_cancel(b->avr, convert, &refs[c]);
    } else if (!b->powered_down) {
        start_conversion(b, c, 1);
    }
}

void hx711_set_stuck_low(hx711_bank_t* b, int c, int stuck) {
    b->chip[c].stuck_low = stuck;
    drive(b, c, b->chip[c].level);
}

double hx711_max_high_us(const hx711_bank_t* b) { return avr_cycles_to_nsec(b->avr, b->max_high_cycles) / 1000.0; }
