// HX711 bank model; see hx711_model.h.
#include "hx711_model.h"

#include <avr_ioport.h>
#include <sim_cycle_timers.h>
#include <sim_time.h>

#define POWERDOWN_US 60
#define SETTLING_PERIODS 4
#define BURST_GAP_US 50

typedef struct {
    hx711_bank_t* bank;
    int chip;
} chip_ref_t;
static chip_ref_t refs[HX711_CHIPS];

static void set_dout(hx711_bank_t* b, int c, int level) { avr_raise_irq(b->dout[c], level ? 1 : 0); }

static avr_cycle_count_t convert(avr_t* avr, avr_cycle_count_t when, void* param) {
    (void)avr;
    chip_ref_t* ref = param;
    hx711_bank_t* b = ref->bank;
    int c = ref->chip;
    if (b->powered_down) return 0;  // restarted by the PD_SCK falling edge
    if (!b->chip[c].dead) {
        if (b->chip[c].in_read) {
            b->chip[c].skipped++;
        } else {
            if (b->chip[c].ready) b->chip[c].overwritten++;
            b->chip[c].value = b->value_fn(c, b->chip[c].conversions, b->value_param);
            b->chip[c].ready = 1;
            set_dout(b, c, 0);
        }
        b->chip[c].conversions++;
    }
    return when + b->chip[c].period;
}

static avr_cycle_count_t powerdown_check(avr_t* avr, avr_cycle_count_t when, void* param) {
    (void)avr;
    (void)when;
    hx711_bank_t* b = param;
    if (b->sck_high && !b->powered_down) {
        b->powered_down = 1;
        b->powerdowns++;
        for (int c = 0; c < HX711_CHIPS; ++c) {
            b->chip[c].ready = b->chip[c].in_read = b->chip[c].bits = 0;
            set_dout(b, c, 1);
            avr_cycle_timer_cancel(b->avr, convert, &refs[c]);
        }
    }
    return 0;
}

static void start_conversions(hx711_bank_t* b, int settling) {
    for (int c = 0; c < HX711_CHIPS; ++c) {
        avr_cycle_timer_cancel(b->avr, convert, &refs[c]);
        avr_cycle_count_t first = b->chip[c].phase + (settling ? SETTLING_PERIODS * b->chip[c].period : 0);
        avr_cycle_timer_register(b->avr, first ? first : 1, convert, &refs[c]);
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
        // A burst starts after PD_SCK was low for BURST_GAP_US; only chips ready then take part.
        int new_burst = avr->cycle - b->sck_fall > avr_usec_to_cycles(avr, BURST_GAP_US);
        for (int c = 0; c < HX711_CHIPS; ++c) {
            if (new_burst && !b->chip[c].in_read) b->chip[c].in_burst = b->chip[c].ready;
            if (!b->chip[c].ready || b->chip[c].dead || !b->chip[c].in_burst) continue;
            b->chip[c].in_read = 1;
            int k = ++b->chip[c].bits;
            if (k <= 24) {
                set_dout(b, c, (b->chip[c].value >> (24 - k)) & 1);
                if (k == 24) {
                    b->chip[c].readouts++;
                    if (b->readout_log) {
                        fprintf(b->readout_log, "%.3f %d %d\n", avr_cycles_to_nsec(avr, avr->cycle) / 1000.0, c,
                                b->chip[c].value);
                    }
                }
            } else {  // 25th pulse: done, DOUT high until the next conversion
                b->chip[c].ready = b->chip[c].in_read = b->chip[c].bits = 0;
                set_dout(b, c, 1);
            }
        }
    } else if (!value && b->sck_high) {
        b->sck_high = 0;
        b->sck_fall = avr->cycle;
        avr_cycle_timer_cancel(avr, powerdown_check, b);
        avr_cycle_count_t high = avr->cycle - b->sck_rise;
        if (high > b->max_high_cycles) b->max_high_cycles = high;
        if (b->powered_down) {
            b->powered_down = 0;
            start_conversions(b, 1);
        }
    }
}

void hx711_init(hx711_bank_t* b, avr_t* avr, double rate_hz, hx711_value_fn fn, void* param) {
    b->avr = avr;
    b->rate_hz = rate_hz;
    b->value_fn = fn;
    b->value_param = param;
    for (int c = 0; c < HX711_CHIPS; ++c) {
        refs[c].bank = b;
        refs[c].chip = c;
        b->dout[c] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2 + c);
        b->chip[c].period = avr_usec_to_cycles(avr, (uint32_t)(1e6 / rate_hz));
        b->chip[c].phase = b->chip[c].period / 3 + avr_usec_to_cycles(avr, 150 * c);  // chips are not in step
        set_dout(b, c, 1);
    }
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0), sck_changed, b);
    start_conversions(b, 0);
}

void hx711_restart(hx711_bank_t* b) {
    b->sck_high = 0;
    b->powered_down = 0;
    for (int c = 0; c < HX711_CHIPS; ++c) {
        b->chip[c].ready = b->chip[c].in_read = b->chip[c].bits = 0;
        set_dout(b, c, 1);
    }
    start_conversions(b, 0);
}

void hx711_set_dead(hx711_bank_t* b, int chip, int dead) {
    b->chip[chip].dead = dead;
    if (dead) {
        b->chip[chip].ready = b->chip[chip].in_read = b->chip[chip].bits = 0;
        set_dout(b, chip, 1);
    }
}

double hx711_max_high_us(const hx711_bank_t* b) { return avr_cycles_to_nsec(b->avr, b->max_high_cycles) / 1000.0; }
