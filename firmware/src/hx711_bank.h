// Six HX711 bridge ADCs sharing one PD_SCK line, read in parallel from one port register.
#pragma once
#include <stdint.h>

#include "protocol/codec.h"

namespace hx711 {

// Configures the pins: DOUT inputs with pull-ups (a missing chip reads "not ready"), PD_SCK low.
void begin();

// Bit c set when channel c's chip signals data ready (DOUT low).
uint8_t ready_mask();

// Clocks one 25-pulse burst (channel A, gain 128) and stores the readings of the channels in `mask`.
// PD_SCK stays high about 1 us per pulse; interrupts are masked per pulse only. Every chip on the shared
// PD_SCK sees the burst, so call it only when every chip that is not known to be dead is ready.
// Returns the channels whose DOUT is still low after the 25th pulse (a healthy chip raises it then).
uint8_t read(uint8_t mask, int32_t readings[protocol::CHANNELS]);

}  // namespace hx711
