// Interrupt-driven oversampling of the on-chip ADC; see analog_bank.h.
#include "analog_bank.h"

#include <avr/interrupt.h>
#include <avr/io.h>

namespace analog {

static volatile uint32_t sums[protocol::CHANNELS];
// Conversions summed per channel since the last frame. 16 bits: at 1 frame/s a channel gets about 3 200
// conversions (250 kHz / 13 cycles / 6 channels); at the cap the sum stops too, so the mean stays right.
// 65 535 × 1023 × 64 < 2^32, so the mean × 64 below fits 32 bits.
static volatile uint16_t counts[protocol::CHANNELS];
static volatile uint8_t saturated_bits;
static volatile uint8_t channel;
static volatile uint8_t cap;
static volatile bool running;

static inline void start_conversion(uint8_t c) {
    ADMUX = _BV(REFS0) | c;  // AVcc reference, right-adjusted
    ADCSRA |= _BV(ADSC);
}

ISR(ADC_vect) {
    uint16_t value = ADC;
    uint8_t c = channel;
    if (counts[c] < 0xFFFF) {
        sums[c] += value;
        counts[c]++;
    }
    if (value == 0 || value >= 1023) saturated_bits |= static_cast<uint8_t>(1 << c);
    c = (c + 1 == protocol::CHANNELS) ? 0 : c + 1;
    channel = c;
    if (running && (cap == 0 || counts[c] < cap)) start_conversion(c);
}

void begin(uint8_t oversampling) {
    cap = oversampling;
    running = true;
    DIDR0 = 0x3F;                                                   // digital inputs off on A0..A5
    ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1);        // 16 MHz / 64 = 250 kHz ADC clock
    channel = 0;
    start_conversion(0);
}

void end() {
    running = false;
    ADCSRA = 0;
}

uint8_t collect(int32_t readings[protocol::CHANNELS], uint8_t& saturated) {
    uint32_t s[protocol::CHANNELS];
    uint16_t n[protocol::CHANNELS];
    uint8_t sreg = SREG;
    cli();
    for (uint8_t c = 0; c < protocol::CHANNELS; ++c) {
        s[c] = sums[c];
        n[c] = counts[c];
        sums[c] = 0;
        counts[c] = 0;
    }
    saturated = saturated_bits;
    saturated_bits = 0;
    // The cap had paused the conversion chain: resume it for the next frame. Not while a conversion runs
    // or its interrupt is pending (the ISR restarts the chain itself): a second start would convert the
    // old channel and the ISR would count that value on the next channel.
    if (running && !(ADCSRA & (_BV(ADSC) | _BV(ADIF)))) start_conversion(channel);
    SREG = sreg;
    uint8_t fresh = 0;
    for (uint8_t c = 0; c < protocol::CHANNELS; ++c) {
        if (!n[c]) continue;
        readings[c] = static_cast<int32_t>((s[c] * 64UL) / n[c]) - 512L * 64L;
        fresh |= static_cast<uint8_t>(1 << c);
    }
    return fresh;
}

}  // namespace analog
