// The on-chip ADC on A0..A5, converted round-robin by an interrupt and averaged per frame.
#pragma once
#include <stdint.h>

#include "protocol/codec.h"

namespace analog {

// Starts interrupt-driven conversions; `oversampling` caps conversions per channel and frame (0: no cap).
void begin(uint8_t oversampling);

// Stops conversions (when the HX711 backend is selected).
void end();

// Takes the averages since the last call (1/64 LSB, mid-scale removed); returns the channels
// that had at least one conversion. Bit c of `saturated` is set when a raw value hit 0 or 1023.
uint8_t collect(int32_t readings[protocol::CHANNELS], uint8_t& saturated);

}  // namespace analog
