#include "wire.h"

#include <string.h>

static const uint8_t MAGIC[4] = {'B', '2', 'H', '2'}; /* "Datagram": offset 0 */

uint16_t b2h_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }

uint32_t b2h_get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

uint64_t b2h_get_u64(const uint8_t *p) { return (uint64_t)b2h_get_u32(p) | ((uint64_t)b2h_get_u32(p + 4) << 32); }

float b2h_get_f32(const uint8_t *p) {
    uint32_t bits = b2h_get_u32(p);
    float value;
    memcpy(&value, &bits, sizeof value); /* IEEE 754 binary32 on every target we build for */
    return value;
}

double b2h_get_f64(const uint8_t *p) {
    uint64_t bits = b2h_get_u64(p);
    double value;
    memcpy(&value, &bits, sizeof value); /* IEEE 754 binary64 */
    return value;
}

uint8_t *b2h_put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    return p + 2;
}

uint8_t *b2h_put_u32(uint8_t *p, uint32_t v) {
    b2h_put_u16(p, (uint16_t)v);
    return b2h_put_u16(p + 2, (uint16_t)(v >> 16));
}

uint8_t *b2h_put_u64(uint8_t *p, uint64_t v) {
    b2h_put_u32(p, (uint32_t)v);
    return b2h_put_u32(p + 4, (uint32_t)(v >> 32));
}

uint8_t *b2h_put_f32(uint8_t *p, float v) {
    uint32_t bits;
    memcpy(&bits, &v, sizeof bits);
    return b2h_put_u32(p, bits);
}

static int known_type(uint8_t type) {
    return (type >= B2H_HELLO && type <= B2H_CONFIGURE) || (type >= B2H_CHALLENGE && type <= B2H_INTERACTIVE_TELEMETRY);
}

int b2h_peek(const uint8_t *data, size_t len, b2h_packet *packet) {
    size_t length;
    if (len < B2H_HEADER_BYTES + B2H_TAG_BYTES || len > B2H_MAX_DATAGRAM) return 0;
    length = b2h_get_u16(data + 20);
    if (memcmp(data, MAGIC, sizeof MAGIC) != 0 || data[4] != B2H_VERSION || !known_type(data[5])
        || b2h_get_u16(data + 6) != 0 || b2h_get_u64(data + 12) > B2H_MAX_SEQUENCE
        || len != B2H_HEADER_BYTES + length + B2H_TAG_BYTES)
        return 0;
    packet->type = data[5];
    packet->session = b2h_get_u32(data + 8);
    packet->sequence = b2h_get_u64(data + 12);
    packet->payload = data + B2H_HEADER_BYTES;
    packet->payload_len = length;
    return 1;
}

size_t b2h_frame(uint8_t *out, uint8_t type, uint32_t session, uint64_t sequence, const uint8_t *payload,
                 size_t len) {
    uint8_t *p = out;
    memcpy(p, MAGIC, sizeof MAGIC);
    p[4] = B2H_VERSION;
    p[5] = type;
    p = b2h_put_u16(p + 6, 0); /* flags: reserved */
    p = b2h_put_u32(p, session);
    p = b2h_put_u64(p, sequence);
    p = b2h_put_u16(p, (uint16_t)len);
    if (len) memcpy(p, payload, len);
    return B2H_HEADER_BYTES + len;
}
