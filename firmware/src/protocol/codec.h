// Wire protocol codec (firmware/PROTOCOL.md): CRC, COBS, frame encoding and the command receiver.
// Plain C++ with no Arduino headers and no heap, so that it is unit-tested natively with g++.
#pragma once
#include <stdint.h>

#include "protocol_constants.h"

namespace protocol {

// CRC-16/CCITT-FALSE over len bytes, continuing from crc.
uint16_t crc16(const uint8_t* data, uint8_t len, uint16_t crc = CRC_INIT);

// COBS-encodes len bytes into out (len + 1 bytes, no delimiter); returns the bytes written.
uint8_t cobs_encode(const uint8_t* in, uint8_t len, uint8_t* out);

// Decodes len COBS bytes (no delimiter) into out; returns the decoded length, or -1 when malformed.
int16_t cobs_decode(const uint8_t* in, uint8_t len, uint8_t* out);

// Writes COBS(type | payload | crc16 LE) 0x00 into out (MAX_ENCODED_BYTES); returns its length, 0 if too long.
uint8_t encode_frame(uint8_t type, const uint8_t* payload, uint8_t len, uint8_t* out);

// Fields of MSG_SAMPLE.
struct SampleFields {
    uint16_t sequence;
    uint32_t mcu_time_us;
    int32_t readings[CHANNELS];  // each within the signed 24-bit range
    uint8_t fresh_mask;
    uint8_t timeout_mask;
    uint8_t saturated_mask;
};

// Fields of MSG_HELLO.
struct HelloFields {
    uint8_t firmware_version[3];
    uint32_t build_id;
    uint8_t backend;
    uint16_t sample_rate_centihz;
    uint8_t streaming;
    uint8_t reset_cause;
    char patch_id[PATCH_ID_BYTES];  // NUL-padded, not NUL-terminated when full
};

uint8_t encode_sample(const SampleFields& sample, uint8_t* out);                  // a MSG_SAMPLE frame
uint8_t encode_hello(const HelloFields& hello, uint8_t* out);                     // a MSG_HELLO frame
uint8_t encode_ack(uint8_t command, uint8_t* out);                                // a MSG_ACK frame
uint8_t encode_error(uint8_t code, uint8_t command, uint8_t* out);                // a MSG_ERROR frame
uint8_t encode_pong(const uint8_t host_time[8], uint32_t mcu_time_us, uint8_t* out);  // a MSG_PONG frame

// A host command, validated.
struct Command {
    uint8_t type;
    uint8_t length;                          // payload bytes
    uint8_t payload[MAX_PAYLOAD_BYTES];
};

// Collects received bytes into frames; push() returns one of these after each byte.
enum class Received : uint8_t { Nothing, Frame, Error };

class FrameReceiver {
public:
    // Takes one byte. On Frame, frame() holds a CRC-checked frame; on Error, error() holds an ERR_* code.
    Received push(uint8_t byte);
    const Command& frame() const { return frame_; }
    uint8_t error() const { return error_; }

private:
    uint8_t buffer_[MAX_ENCODED_BYTES];
    uint8_t length_ = 0;
    bool overflow_ = false;
    Command frame_{};
    uint8_t error_ = 0;
};

// Whether id[0..length) may be a patch id: [A-Za-z0-9._-]{1,16}, not only dots.
bool valid_patch_id(const uint8_t* id, uint8_t length);

// Checks a received frame against the command table: 0 when valid, else an ERR_* code.
uint8_t validate_command(const Command& command);

}  // namespace protocol
