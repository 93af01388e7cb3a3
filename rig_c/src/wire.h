/* Protocol v2 framing (docs/rig-protocol.md, "Datagram" and "Packet types"): little-endian
 * fields read and written byte by byte, so the code is the same on any target. */
#ifndef B2H_WIRE_H
#define B2H_WIRE_H

#include <stddef.h>
#include <stdint.h>

#define B2H_HEADER_BYTES 22   /* "Datagram": magic 4, version 1, type 1, flags 2, session 4, sequence 8, length 2 */
#define B2H_TAG_BYTES 32      /* "Datagram": HMAC-SHA256 */
#define B2H_MAX_DATAGRAM 1400 /* "Rig protocol": one datagram is at most 1400 bytes */
#define B2H_VERSION 2
#define B2H_MAX_SEQUENCE UINT64_C(0x7fffffffffffffff) /* "Datagram": at most 2^63 - 1 */
#define B2H_MAX_SAMPLE_INDEX (UINT64_C(1) << 48)     /* "Packet types": sample indices <= 2^48 */

/* "Packet types" */
enum { B2H_HELLO = 1, B2H_ARM = 2, B2H_START = 3, B2H_STOP = 4, B2H_REFERENCE = 5, B2H_STATUS_REQUEST = 6,
       B2H_CONFIGURE = 7, B2H_CHALLENGE = 16, B2H_STATUS = 17, B2H_TELEMETRY = 18, B2H_INTERACTIVE_TELEMETRY = 19 };

/* Payload sizes ("Packet types"). */
#define B2H_HELLO_BYTES 12     /* nonce 8, period 4 */
#define B2H_ARM_BYTES 28       /* period 4, nonce 8, challenge 8, first sample 8 */
#define B2H_START_BYTES 12     /* lead 4, samples 8 */
#define B2H_REFERENCE_HEAD 14  /* first sample 8, period 4, count 2; then count float32 */
#define B2H_CHALLENGE_BYTES 16 /* nonce 8, challenge 8 */
#define B2H_STATUS_BYTES 30    /* armed 1, running 1, reason 2, four dropped counters 4 each, sample 8, port 2 */
#define B2H_TELEMETRY_HEAD 12  /* first sample 8, count 2, OR of the flags 2 */
#define B2H_RECORD_BYTES 18    /* "Telemetry record": four float32, uint16 flags */
#define B2H_INTERACTIVE_RECORD_BYTES 36 /* "Interactive mode": the 18, four float32 more, uint16 phase */
#define B2H_CONFIGURE_HEAD 8   /* mode 1, 0 1, count 2, layout 4; then count float64 */

/* Telemetry flags ("Telemetry record"). */
enum { B2H_FLAG_WATCHDOG = 1 << 0, B2H_FLAG_LIMITED = 1 << 1, B2H_FLAG_CLIPPED = 1 << 2,
       B2H_FLAG_NOT_ARMED = 1 << 3, B2H_FLAG_INVALID_INPUT = 1 << 4, B2H_FLAG_HELD = 1 << 5 };

typedef struct {
    uint8_t type;
    uint32_t session;
    uint64_t sequence;
    const uint8_t *payload;
    size_t payload_len;
} b2h_packet;

uint16_t b2h_get_u16(const uint8_t *p);
uint32_t b2h_get_u32(const uint8_t *p);
uint64_t b2h_get_u64(const uint8_t *p);
float b2h_get_f32(const uint8_t *p);
double b2h_get_f64(const uint8_t *p);
uint8_t *b2h_put_u16(uint8_t *p, uint16_t v);
uint8_t *b2h_put_u32(uint8_t *p, uint32_t v);
uint8_t *b2h_put_u64(uint8_t *p, uint64_t v);
uint8_t *b2h_put_f32(uint8_t *p, float v);

/* The header's fields if the framing is valid (size, magic, version, known type, flags 0,
 * sequence, length), else 0. The tag is not checked: cheap enough for every datagram of a flood. */
int b2h_peek(const uint8_t *data, size_t len, b2h_packet *packet);

/* Writes header and payload to out (room for len + header + tag); returns the bytes written,
 * the tag still to be appended. */
size_t b2h_frame(uint8_t *out, uint8_t type, uint32_t session, uint64_t sequence, const uint8_t *payload,
                 size_t len);

#endif
