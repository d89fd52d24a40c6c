// Parallel HX711 reader; see hx711_bank.h.
#include "hx711_bank.h"

#include <avr/interrupt.h>
#include <util/delay_basic.h>

#include "board.h"

namespace hx711 {

void begin() {
    HX711_DOUT_DDR &= static_cast<uint8_t>(~HX711_DOUT_MASK);
    HX711_DOUT_PORT |= HX711_DOUT_MASK;  // pull-ups
    HX711_SCK_PORT &= static_cast<uint8_t>(~_BV(HX711_SCK_BIT));
    HX711_SCK_DDR |= _BV(HX711_SCK_BIT);
}

uint8_t ready_mask() {
    return static_cast<uint8_t>(~HX711_DOUT_PIN_REG & HX711_DOUT_MASK) >> HX711_DOUT_SHIFT;
}

// One PD_SCK pulse; returns PIND sampled while PD_SCK is high (the HX711 shifts on the rising edge).
static inline uint8_t pulse() {
    uint8_t sreg = SREG;
    cli();
    HX711_SCK_PORT |= _BV(HX711_SCK_BIT);
    _delay_loop_1(5);  // 15 cycles: the HX711 needs 0.2 us high and 0.1 us before DOUT is valid
    uint8_t pins = HX711_DOUT_PIN_REG;
    HX711_SCK_PORT &= static_cast<uint8_t>(~_BV(HX711_SCK_BIT));
    SREG = sreg;
    _delay_loop_1(5);  // PD_SCK low time, at least 0.2 us
    return pins;
}

uint8_t read(uint8_t mask, int32_t readings[protocol::CHANNELS]) {
    uint8_t bits[24];
    for (uint8_t i = 0; i < 24; ++i) bits[i] = pulse();
    pulse();  // 25th pulse: next conversion on channel A, gain 128; DOUT goes high
    uint8_t still_low = ready_mask();
    for (uint8_t c = 0; c < protocol::CHANNELS; ++c) {
        if (!(mask & (1 << c))) continue;
        uint8_t pin = _BV(c + HX711_DOUT_SHIFT);
        uint32_t value = 0;
        for (uint8_t i = 0; i < 24; ++i) value = (value << 1) | ((bits[i] & pin) ? 1 : 0);
        if (value & 0x800000UL) value |= 0xFF000000UL;  // sign-extend the 24-bit two's complement
        readings[c] = static_cast<int32_t>(value);
    }
    return still_low;
}

}  // namespace hx711
