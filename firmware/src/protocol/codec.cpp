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
    put_u16(p, s.sequence);
    put_u32(p + 2, s.mcu_time_us);
    for (uint8_t c = 0; c < CHANNELS; ++c) {
        uint32_t v = static_cast<uint32_t>(s.readings[c]);
        p[6 + 3 * c] = v & 0xFF;
        p[7 + 3 * c] = (v >> 8) & 0xFF;
        p[8 + 3 * c] = (v >> 16) & 0xFF;
    }
    p[24] = s.fresh_mask;
    p[25] = s.timeout_mask;
    p[26] = s.saturated_mask;
    return encode_frame(MSG_SAMPLE, p, sizeof p, out);
}

uint8_t encode_hello(const HelloFields& h, uint8_t* out) {
    uint8_t p[MSG_HELLO_PAYLOAD_BYTES];
    p[0] = PROTOCOL_VERSION;
    p[1] = h.firmware_version[0];
    p[2] = h.firmware_version[1];
    p[3] = h.firmware_version[2];
    put_u32(p + 4, h.build_id);
    p[8] = h.backend;
    p[9] = CHANNELS;
    put_u16(p + 10, h.sample_rate_centihz);
    p[12] = h.streaming;
    p[13] = h.reset_cause;
    memcpy(p + 14, h.patch_id, PATCH_ID_BYTES);
    return encode_frame(MSG_HELLO, p, sizeof p, out);
}

uint8_t encode_ack(uint8_t command, uint8_t* out) { return encode_frame(MSG_ACK, &command, 1, out); }

uint8_t encode_error(uint8_t code, uint8_t command, uint8_t* out) {
    uint8_t p[2] = {code, command};
    return encode_frame(MSG_ERROR, p, sizeof p, out);
}

uint8_t encode_pong(const uint8_t host_time[8], uint32_t mcu_time_us, uint8_t* out) {
    uint8_t p[MSG_PONG_PAYLOAD_BYTES];
    memcpy(p, host_time, 8);
    put_u32(p + 8, mcu_time_us);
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
            uint16_t rate = static_cast<uint16_t>(c.payload[0] | (c.payload[1] << 8));
            if (rate < ANALOG_RATE_MIN_HZ || rate > ANALOG_RATE_MAX_HZ) return ERR_BAD_VALUE;
            return c.payload[2] <= ANALOG_OVERSAMPLING_MAX ? 0 : ERR_BAD_VALUE;
        }
        case CMD_PING:
            return c.length == CMD_PING_PAYLOAD_BYTES ? 0 : ERR_BAD_LENGTH;
        case CMD_SET_BACKEND:
            if (c.length != CMD_SET_BACKEND_PAYLOAD_BYTES) return ERR_BAD_LENGTH;
            return c.payload[0] <= BACKEND_ANALOG ? 0 : ERR_BAD_VALUE;
        default:
            return ERR_UNKNOWN_COMMAND;
    }
}

}  // namespace protocol
