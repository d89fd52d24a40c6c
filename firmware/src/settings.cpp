// Non-blocking EEPROM settings; see settings.h.
#include "settings.h"

#include <avr/eeprom.h>
#include <string.h>

namespace settings {

static const uint8_t MAGIC = 0x5A;  // EEPROM byte 0 once settings were stored
static const uint8_t BASE = 1;
static uint8_t pending[sizeof(Settings)];
// Write state: 0..size-1 data bytes, size: the magic byte, size+1: waiting for it, size+2: idle.
static const uint8_t IDLE = sizeof(Settings) + 2;
static uint8_t next_byte = IDLE;

void load(Settings& out) {
    if (eeprom_read_byte(reinterpret_cast<const uint8_t*>(0)) != MAGIC) {
        memset(out.patch_id, 0, sizeof out.patch_id);
        out.backend = protocol::BACKEND_HX711;
        out.analog_rate_hz = protocol::ANALOG_RATE_DEFAULT_HZ;
        out.analog_oversampling = 0;
        return;
    }
    eeprom_read_block(&out, reinterpret_cast<const void*>(BASE), sizeof out);
    if (out.backend > protocol::BACKEND_ANALOG) out.backend = protocol::BACKEND_HX711;
    // An id stored by an older firmware that allowed any printable character reads as never set.
    uint8_t length = static_cast<uint8_t>(strnlen(out.patch_id, sizeof out.patch_id));
    if (length && !protocol::valid_patch_id(reinterpret_cast<const uint8_t*>(out.patch_id), length)) {
        memset(out.patch_id, 0, sizeof out.patch_id);
    }
    if (out.analog_rate_hz < protocol::ANALOG_RATE_MIN_HZ || out.analog_rate_hz > protocol::ANALOG_RATE_MAX_HZ) {
        out.analog_rate_hz = protocol::ANALOG_RATE_DEFAULT_HZ;
    }
}

void store(const Settings& s) {
    memcpy(pending, &s, sizeof pending);
    next_byte = 0;
}

bool poll() {
    if (next_byte == IDLE || !eeprom_is_ready()) return false;
    if (next_byte < sizeof(Settings)) {
        eeprom_update_byte(reinterpret_cast<uint8_t*>(BASE + next_byte), pending[next_byte]);
    } else if (next_byte == sizeof(Settings)) {
        eeprom_update_byte(reinterpret_cast<uint8_t*>(0), MAGIC);
    }
    return ++next_byte == IDLE;
}

}  // namespace settings
