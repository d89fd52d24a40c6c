// Settings kept in EEPROM (patch id, backend, analog rate), written without blocking the loop.
#pragma once
#include <stdint.h>

#include "protocol/codec.h"

namespace settings {

struct Settings {
    char patch_id[protocol::PATCH_ID_BYTES];
    uint8_t backend;
    uint16_t analog_rate_hz;
    uint8_t analog_oversampling;
};

// Reads the settings (defaults when the EEPROM was never written).
void load(Settings& out);

// Starts writing the settings; poll() writes one byte at a time as the EEPROM becomes free.
void store(const Settings& s);

// Advances a pending write; returns true once, when the write has completed.
bool poll();

}  // namespace settings
