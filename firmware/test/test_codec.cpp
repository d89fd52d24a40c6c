// Native unit tests of the firmware's protocol codec against the shared vectors (protocol_vectors.json).
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "../src/protocol/codec.h"

using json = nlohmann::json;
using Bytes = std::vector<uint8_t>;

static int failures = 0, checks = 0;
#define CHECK(cond, what)                                                         \
    do {                                                                          \
        ++checks;                                                                 \
        if (!(cond)) {                                                            \
            ++failures;                                                           \
            std::fprintf(stderr, "FAIL %s:%d %s: %s\n", __FILE__, __LINE__, std::string(what).c_str(), #cond); \
        }                                                                         \
    } while (0)

static Bytes hex(const std::string& s) {
    Bytes out;
    for (size_t i = 0; i + 1 < s.size(); i += 2) out.push_back(static_cast<uint8_t>(std::stoul(s.substr(i, 2), nullptr, 16)));
    return out;
}

static Bytes encode_from_fields(const json& f, int type) {
    uint8_t out[protocol::MAX_ENCODED_BYTES];
    uint8_t n = 0;
    const json& v = f["fields"];
    if (type == protocol::MSG_SAMPLE) {
        protocol::SampleFields s{};
        s.sequence = v["sequence"];
        s.mcu_time_us = v["mcu_time_us"];
        for (int c = 0; c < protocol::CHANNELS; ++c) s.readings[c] = v["readings"][c];
        s.fresh_mask = v["fresh_mask"];
        s.timeout_mask = v["timeout_mask"];
        s.saturated_mask = v["saturated_mask"];
        n = protocol::encode_sample(s, out);
    } else if (type == protocol::MSG_HELLO) {
        protocol::HelloFields h{};
        for (int i = 0; i < 3; ++i) h.firmware_version[i] = v["firmware_version"][i];
        h.build_id = v["build_id"];
        h.backend = v["backend"];
        h.sample_rate_centihz = v["sample_rate_centihz"];
        h.streaming = v["streaming"];
        h.reset_cause = v["reset_cause"];
        std::string id = v["patch_id"];
        std::strncpy(h.patch_id, id.c_str(), protocol::PATCH_ID_BYTES);
        n = protocol::encode_hello(h, out);
    } else if (type == protocol::MSG_ACK) {
        n = protocol::encode_ack(v["command"], out);
    } else if (type == protocol::MSG_ERROR) {
        n = protocol::encode_error(v["code"], v["command"], out);
    } else if (type == protocol::MSG_PONG) {
        Bytes be = hex(v["host_time"]);  // written big-endian in the file, little-endian on the wire
        uint8_t host_time[8];
        for (int i = 0; i < 8; ++i) host_time[i] = be[7 - i];
        n = protocol::encode_pong(host_time, v["mcu_time_us"], out);
    }
    return Bytes(out, out + n);
}

struct Decoded {
    std::vector<protocol::Command> frames;
    int errors = 0;
};

static Decoded receive(const Bytes& wire) {
    protocol::FrameReceiver rx;
    Decoded d;
    for (uint8_t b : wire) {
        protocol::Received r = rx.push(b);
        if (r == protocol::Received::Frame) d.frames.push_back(rx.frame());
        if (r == protocol::Received::Error) ++d.errors;
    }
    return d;
}

int main(int argc, char** argv) {
    const char* path = argc > 1 ? argv[1] : "protocol_vectors.json";
    std::ifstream in(path);
    if (!in) {
        std::fprintf(stderr, "cannot open %s\n", path);
        return 2;
    }
    json doc = json::parse(in);
    CHECK(doc["protocol_version"] == protocol::PROTOCOL_VERSION, "protocol version");

    for (const json& c : doc["crc"]) {
        Bytes data = hex(c["data"]);
        CHECK(protocol::crc16(data.data(), data.size()) == c["crc"].get<int>(), "crc " + c["data"].get<std::string>());
    }
    for (const json& c : doc["cobs"]) {
        Bytes decoded = hex(c["decoded"]), encoded = hex(c["encoded"]);
        uint8_t out[300];
        uint8_t n = protocol::cobs_encode(decoded.data(), decoded.size(), out);
        CHECK(Bytes(out, out + n) == encoded, "cobs encode " + c["decoded"].get<std::string>());
        int16_t m = protocol::cobs_decode(encoded.data(), encoded.size(), out);
        CHECK(m >= 0 && Bytes(out, out + m) == decoded, "cobs decode " + c["encoded"].get<std::string>());
    }
    std::vector<Bytes> payloads;
    std::vector<int> types;
    for (const json& f : doc["frames"]) {
        int type = f["type"];
        Bytes wire = hex(f["wire"]), payload = hex(f["payload"]);
        types.push_back(type);
        payloads.push_back(payload);
        CHECK(encode_from_fields(f, type) == wire, "encode " + f["name"].get<std::string>());
        Decoded d = receive(wire);
        CHECK(d.errors == 0 && d.frames.size() == 1, "receive " + f["name"].get<std::string>());
        if (d.frames.size() == 1) {
            CHECK(d.frames[0].type == type, "type " + f["name"].get<std::string>());
            CHECK(Bytes(d.frames[0].payload, d.frames[0].payload + d.frames[0].length) == payload,
                  "payload " + f["name"].get<std::string>());
        }
        CHECK(wire.size() <= protocol::MAX_ENCODED_BYTES, "max length " + f["name"].get<std::string>());
    }
    for (const json& c : doc["commands"]) {
        Decoded d = receive(hex(c["wire"]));
        CHECK(d.frames.size() == 1, "command frame " + c["name"].get<std::string>());
        if (d.frames.size() == 1) {
            CHECK(protocol::validate_command(d.frames[0]) == c["error"].get<int>(), "validate " + c["name"].get<std::string>());
        }
    }
    for (const json& s : doc["streams"]) {
        Decoded d = receive(hex(s["wire"]));
        const json& strict = s["strict"];
        CHECK(d.frames.size() == strict.size(), "stream frames " + s["name"].get<std::string>());
        for (size_t i = 0; i < d.frames.size() && i < strict.size(); ++i) {
            int k = strict[i];
            CHECK(d.frames[i].type == types[k] &&
                      Bytes(d.frames[i].payload, d.frames[i].payload + d.frames[i].length) == payloads[k],
                  "stream frame " + s["name"].get<std::string>());
        }
        int expected_errors = 0;
        for (auto& kv : s["errors"].items()) expected_errors += kv.value().get<int>();
        CHECK(d.errors == expected_errors, "stream errors " + s["name"].get<std::string>());
    }
    std::printf("%d passed, %d failed\n", checks - failures, failures);
    return failures ? 1 : 0;
}
