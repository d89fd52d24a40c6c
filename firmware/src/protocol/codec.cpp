// Wire protocol codec; see codec.h and firmware/PROTOCOL.md.
#include "codec.h"

#include <string.h>

namespace protocol {

uint16_t crc16(const uint8_t* data, uint8_t len, uint16_t crc) {
    for (uint8_t i = 0; i < len; ++i) {
        crc ^= static_cast<uint16_t>(data[i]) << 8;
        for (uint8_t bit = 0; bit < 8; ++bit) {
            crc = (crc & 0x8000) ? static_cast<uint16_t>((crc << 1) ^ CRC_POLY) : static_cast<uint16_t>(crc << 1);
        }
    }
    return crc;
}

uint8_t cobs_encode(const uint8_t* in, uint8_t len, uint8_t* out) {
    uint8_t code_at = 0, written = 1, code = 1;
    for (uint8_t i = 0; i < len; ++i) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = written++;
            code = 1;
        } else {
            out[written++] = in[i];
            if (++code == 0xFF) {  // unreachable for frames under 254 bytes, kept for completeness
                out[code_at] = code;
                code_at = written++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return written;
}

int16_t cobs_decode(const uint8_t* in, uint8_t len, uint8_t* out) {
    uint8_t i = 0, written = 0;
    while (i < len) {
        uint8_t code = in[i++];
        if (code == 0 || static_cast<uint16_t>(i) + code - 1 > len) return -1;
        for (uint8_t k = 1; k < code; ++k) {
            if (in[i] == 0) return -1;
            out[written++] = in[i++];
        }
        if (code != 0xFF && i < len) out[written++] = 0;
    }
    return written;
}

uint8_t encode_frame(uint8_t type, const uint8_t* payload, uint8_t len, uint8_t* out) {
    if (len > MAX_PAYLOAD_BYTES) return 0;
    uint8_t body[MAX_FRAME_BYTES];
    body[0] = type;
    memcpy(body + 1, payload, len);
    uint16_t crc = crc16(body, len + 1);
    body[len + 1] = crc & 0xFF;
    body[len + 2] = crc >> 8;
    uint8_t n = cobs_encode(body, len + 3, out);
    out[n++] = FRAME_DELIMITER;
    return n;
}

static void put_u16(uint8_t* p, uint16_t v) { p[0] = v & 0xFF; p[1] = v >> 8; }
static void put_u32(uint8_t* p, uint32_t v) {
    for (uint8_t i = 0; i < 4; ++i) p[i] = static_cast<uint8_t>(v >> (8 * i));
}

uint8_t encode_sample(const SampleFields& s, uint8_t* out) {
    uint8_t p[MSG_SAMPLE_PAYLOAD_BYTES];
    put_u16(p + MSG_SAMPLE_SEQUENCE_OFFSET, s.sequence);
    put_u32(p + MSG_SAMPLE_MCU_TIME_US_OFFSET, s.mcu_time_us);
    for (uint8_t c = 0; c < CHANNELS; ++c) {
        uint32_t v = static_cast<uint32_t>(s.readings[c]);
        uint8_t* at = p + MSG_SAMPLE_READINGS_OFFSET + 3 * c;  // i24, little-endian
        at[0] = v & 0xFF;
        at[1] = (v >> 8) & 0xFF;
        at[2] = (v >> 16) & 0xFF;
    }
    p[MSG_SAMPLE_FRESH_MASK_OFFSET] = s.fresh_mask;
    p[MSG_SAMPLE_TIMEOUT_MASK_OFFSET] = s.timeout_mask;
    p[MSG_SAMPLE_SATURATED_MASK_OFFSET] = s.saturated_mask;
    return encode_frame(MSG_SAMPLE, p, sizeof p, out);
}

uint8_t encode_hello(const HelloFields& h, uint8_t* out) {
    uint8_t p[MSG_HELLO_PAYLOAD_BYTES];
    p[MSG_HELLO_PROTOCOL_VERSION_OFFSET] = PROTOCOL_VERSION;
    p[MSG_HELLO_FIRMWARE_MAJOR_OFFSET] = h.firmware_version[0];
    p[MSG_HELLO_FIRMWARE_MINOR_OFFSET] = h.firmware_version[1];
    p[MSG_HELLO_FIRMWARE_PATCH_OFFSET] = h.firmware_version[2];
    put_u32(p + MSG_HELLO_BUILD_ID_OFFSET, h.build_id);
    p[MSG_HELLO_BACKEND_OFFSET] = h.backend;
    p[MSG_HELLO_CHANNELS_OFFSET] = CHANNELS;
    put_u16(p + MSG_HELLO_SAMPLE_RATE_CENTIHZ_OFFSET, h.sample_rate_centihz);
    p[MSG_HELLO_STREAMING_OFFSET] = h.streaming;
    p[MSG_HELLO_RESET_CAUSE_OFFSET] = h.reset_cause;
    memcpy(p + MSG_HELLO_PATCH_ID_OFFSET, h.patch_id, PATCH_ID_BYTES);
    return encode_frame(MSG_HELLO, p, sizeof p, out);
}

uint8_t encode_ack(uint8_t command, uint8_t* out) { return encode_frame(MSG_ACK, &command, 1, out); }

uint8_t encode_error(uint8_t code, uint8_t command, uint8_t* out) {
    uint8_t p[MSG_ERROR_PAYLOAD_BYTES];
    p[MSG_ERROR_CODE_OFFSET] = code;
    p[MSG_ERROR_COMMAND_OFFSET] = command;
    return encode_frame(MSG_ERROR, p, sizeof p, out);
}

uint8_t encode_pong(const uint8_t host_time[8], uint32_t mcu_time_us, uint8_t* out) {
    uint8_t p[MSG_PONG_PAYLOAD_BYTES];
    memcpy(p + MSG_PONG_HOST_TIME_OFFSET, host_time, 8);
    put_u32(p + MSG_PONG_MCU_TIME_US_OFFSET, mcu_time_us);
    return encode_frame(MSG_PONG, p, sizeof p, out);
}

Received FrameReceiver::push(uint8_t byte) {
    if (byte != FRAME_DELIMITER) {
        if (length_ < MAX_ENCODED_BYTES - 1) buffer_[length_++] = byte;
        else overflow_ = true;
        return Received::Nothing;
    }
    uint8_t length = length_;
    bool overflow = overflow_;
    length_ = 0;
    overflow_ = false;
    if (length == 0 && !overflow) return Received::Nothing;  // idle delimiters are allowed
    uint8_t body[MAX_ENCODED_BYTES];
    int16_t n = overflow ? -1 : cobs_decode(buffer_, length, body);
    if (n < 3 || n > MAX_FRAME_BYTES) {
        error_ = ERR_BAD_FRAME;
        return Received::Error;
    }
    uint16_t crc = static_cast<uint16_t>(body[n - 2] | (body[n - 1] << 8));
    if (crc16(body, n - 2) != crc) {
        error_ = ERR_BAD_CRC;
        return Received::Error;
    }
    frame_.type = body[0];
    frame_.length = static_cast<uint8_t>(n - 3);
    memcpy(frame_.payload, body + 1, frame_.length);
    return Received::Frame;
}

bool valid_patch_id(const uint8_t* id, uint8_t length) {
    // [A-Za-z0-9._-]{1,16}, not only dots: the host names files after it (PROTOCOL.md, CMD_SET_PATCH_ID)
    if (length < 1 || length > PATCH_ID_BYTES) return false;
    bool only_dots = true;
    for (uint8_t i = 0; i < length; ++i) {
        uint8_t ch = id[i];
        bool alnum = (ch >= '0' && ch <= '9') || (ch >= 'A' && ch <= 'Z') || (ch >= 'a' && ch <= 'z');
        if (!alnum && ch != '.' && ch != '_' && ch != '-') return false;
        if (ch != '.') only_dots = false;
    }
    return !only_dots;
}

uint8_t validate_command(const Command& c) {
    switch (c.type) {
        case CMD_HELLO:
        case CMD_START:
        case CMD_STOP:
            return c.length == CMD_HELLO_PAYLOAD_BYTES ? 0 : ERR_BAD_LENGTH;  // HELLO, START, STOP: empty
        case CMD_SET_PATCH_ID:
            if (c.length < 1 || c.length > PATCH_ID_BYTES) return ERR_BAD_LENGTH;
            return valid_patch_id(c.payload, c.length) ? 0 : ERR_BAD_VALUE;
        case CMD_SET_ANALOG_RATE: {
            if (c.length != CMD_SET_ANALOG_RATE_PAYLOAD_BYTES) return ERR_BAD_LENGTH;
            const uint8_t* at = c.payload + CMD_SET_ANALOG_RATE_RATE_HZ_OFFSET;
            uint16_t rate = static_cast<uint16_t>(at[0] | (at[1] << 8));
            if (rate < ANALOG_RATE_MIN_HZ || rate > ANALOG_RATE_MAX_HZ) return ERR_BAD_VALUE;
            return c.payload[CMD_SET_ANALOG_RATE_OVERSAMPLING_OFFSET] <= ANALOG_OVERSAMPLING_MAX ? 0 : ERR_BAD_VALUE;
        }
        case CMD_PING:
            return c.length == CMD_PING_PAYLOAD_BYTES ? 0 : ERR_BAD_LENGTH;
        case CMD_SET_BACKEND:
            if (c.length != CMD_SET_BACKEND_PAYLOAD_BYTES) return ERR_BAD_LENGTH;
            return c.payload[CMD_SET_BACKEND_BACKEND_OFFSET] <= BACKEND_ANALOG ? 0 : ERR_BAD_VALUE;
        default:
            return ERR_UNKNOWN_COMMAND;
    }
}

}  // namespace protocol
