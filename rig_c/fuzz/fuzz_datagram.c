/* Fuzz target for the rig's datagram handling (make fuzz), under AddressSanitizer and UBSan.
 *
 * Each input opens a fresh session (HELLO, CHALLENGE, ARM, as a host does), then plays
 * records [op][length, uint16 LE][bytes]: op % 4 = 0 the bytes as a raw datagram; 1 a
 * session packet tagged with the session key (type, sequence, payload from the bytes),
 * so the fuzz reaches the payload checks, the replay window, START and the reference
 * window; 2 the same tagged with the pre-shared key (HELLO, ARM while a session exists);
 * 3 a tick (measured torque and time step from the bytes). Bit 2 of op sends it from
 * another address. After every call: the duty in [0, 1] and every outgoing datagram well
 * framed, or abort(). An input whose first byte has bit 7 set starts the session first (a
 * 30-sample lead and START), so the fuzz also meets a running stream.
 *
 * With clang, libFuzzer drives it (-fsanitize=fuzzer). Otherwise B2H_FUZZ_DRIVER adds a
 * main() that feeds it random inputs for the given number of seconds. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "b2h_rig.h"
#include "mac.h"
#include "wire.h"

static const uint8_t KEY[] = "fuzz-key-0123456789abcdef";
static const uint8_t SECRET[32] = {7, 7, 7};
static const b2h_address HOST = {0x7F000001u, 40000}, OTHER = {0x7F000002u, 40001};
enum { SESSION = 0x5EED0001u, NONCE = 0x1234 };
static b2h_rig rig; /* static, as a real-time program keeps it */
static b2h_mac *key, *session_key;

/* The datagram in a heap block of exactly its size, so that ASan sees any read past its end. */
static void deliver(const uint8_t *data, size_t len, const b2h_address *from, double now) {
    uint8_t *copy = malloc(len ? len : 1);
    if (copy == NULL) abort();
    if (len) memcpy(copy, data, len);
    b2h_rig_on_datagram(&rig, copy, len, from, now);
    free(copy);
}

static void drain(void) {
    uint8_t buffer[B2H_MAX_OUTGOING];
    b2h_address to;
    b2h_packet packet;
    size_t n;
    while ((n = b2h_rig_next_outgoing(&rig, buffer, sizeof buffer, &to)) != 0) {
        if (!b2h_peek(buffer, n, &packet)) abort(); /* the rig sent something ill-framed */
    }
}

static void send_tagged(b2h_mac *mac, uint8_t type, uint32_t session, uint64_t sequence, const uint8_t *payload,
                        size_t len, const b2h_address *from, double now) {
    uint8_t datagram[B2H_MAX_DATAGRAM + B2H_HEADER_BYTES + B2H_TAG_BYTES];
    size_t n;
    if (len > B2H_MAX_DATAGRAM) len = B2H_MAX_DATAGRAM; /* framed as is: the rig judges the size */
    n = b2h_frame(datagram, type, session, sequence, payload, len);
    if (!b2h_mac_compute(mac, datagram, n, datagram + n)) abort();
    deliver(datagram, n + B2H_TAG_BYTES, from, now);
}

/* HELLO, CHALLENGE, ARM: the session key set as the host sets it. */
static void open_session(double now) {
    uint8_t payload[B2H_ARM_BYTES], answer[B2H_MAX_OUTGOING], label[32];
    b2h_address to;
    uint64_t challenge;
    b2h_put_u32(b2h_put_u64(payload, NONCE), 1000);
    send_tagged(key, B2H_HELLO, SESSION, 1, payload, B2H_HELLO_BYTES, &HOST, now);
    if (b2h_rig_next_outgoing(&rig, answer, sizeof answer, &to) == 0) abort(); /* the CHALLENGE */
    challenge = b2h_get_u64(answer + B2H_HEADER_BYTES + 8);
    b2h_put_u64(b2h_put_u64(b2h_put_u64(b2h_put_u32(payload, 1000), NONCE), challenge), 0);
    send_tagged(key, B2H_ARM, SESSION, 2, payload, B2H_ARM_BYTES, &HOST, now);
    drain();
    if (!rig.session.open) abort(); /* the handshake itself must work, or the fuzz tests nothing */
    memcpy(label, "B2H2 session", 12);
    b2h_put_u64(b2h_put_u64(b2h_put_u32(label + 12, SESSION), NONCE), challenge);
    if (!b2h_mac_compute(key, label, 32, label) || !b2h_mac_set_key(session_key, label, 32)) abort();
}

/* The lead (samples 0-29 at 100 N mm) and START, as the host sends them. */
static void start_stream(double now) {
    uint8_t payload[B2H_REFERENCE_HEAD + 4 * 30], *p = b2h_put_u16(b2h_put_u32(b2h_put_u64(payload, 0), 1000), 30);
    int i;
    for (i = 0; i < 30; ++i) p = b2h_put_f32(p, 100.0f);
    send_tagged(session_key, B2H_REFERENCE, SESSION, 3, payload, sizeof payload, &HOST, now);
    b2h_put_u64(b2h_put_u32(payload, 30), 0);
    send_tagged(session_key, B2H_START, SESSION, 4, payload, B2H_START_BYTES, &HOST, now);
    drain();
    if (!rig.session.running) abort();
}

static unsigned long started; /* inputs that got a session running: the fuzz reaches the stream */

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    double now = 1.5, duty;
    size_t at = 0;
    if (key == NULL) { /* once per process */
        key = b2h_mac_new();
        session_key = b2h_mac_new();
        if (key == NULL || session_key == NULL || !b2h_mac_set_key(key, KEY, sizeof KEY - 1)) abort();
    }
    if (b2h_rig_init(&rig, KEY, sizeof KEY - 1, SECRET, NULL) != B2H_OK) abort();
    open_session(now);
    if (size > 0 && data[0] & 0x80) start_stream(now);
    while (at + 3 <= size) {
        uint8_t op = data[at];
        size_t n = (size_t)data[at + 1] | (size_t)data[at + 2] << 8;
        const uint8_t *bytes = data + at + 3;
        const b2h_address *from = op & 4 ? &OTHER : &HOST;
        if (n > size - at - 3) n = size - at - 3;
        at += 3 + n;
        switch (op % 4) {
        case 0:
            deliver(bytes, n, from, now);
            drain();
            break;
        case 1:
        case 2:
            if (n >= 9) send_tagged(op % 4 == 1 ? session_key : key, bytes[0], SESSION + (op >> 3 & 1),
                                    b2h_get_u64(bytes + 1) & B2H_MAX_SEQUENCE, bytes + 9, n - 9, from, now);
            drain();
            break;
        default:
            now += 1e-3 * (1.0 + (n >= 5 ? bytes[4] : 0));
            started += rig.session.running;
            duty = b2h_rig_tick(&rig, now, 0.0, n >= 4 ? (double)b2h_get_f32(bytes) : 100.0, NAN);
            if (!(duty >= 0.0 && duty <= 1.0)) abort();
            drain();
        }
    }
    b2h_rig_release(&rig);
    return 0;
}

#ifdef B2H_FUZZ_DRIVER
/* Without libFuzzer: random inputs of random records for argv[1] seconds (default 10). */
static uint64_t state = 0x9E3779B97F4A7C15u;
static uint64_t next_random(void) { /* xorshift64: reproducible */
    state ^= state << 13;
    state ^= state >> 7;
    state ^= state << 17;
    return state;
}

int main(int argc, char **argv) {
    static uint8_t input[1 << 16];
    double seconds = argc > 1 ? atof(argv[1]) : 10.0;
    clock_t start = clock();
    unsigned long inputs = 0;
    while ((double)(clock() - start) / CLOCKS_PER_SEC < seconds) {
        size_t size = 0, records = 1 + next_random() % 40, r, j;
        for (r = 0; r < records && size + 3 + 2100 < sizeof input; ++r) {
            uint8_t op = (uint8_t)next_random(), type = (uint8_t)(1 + next_random() % 6), *bytes = input + size + 3;
            size_t n = next_random() % 4 ? next_random() % 64 : next_random() % 2100;
            if (next_random() % 4) op &= 3; /* mostly the host's own address and session */
            if ((op % 4 == 1 || op % 4 == 2) && next_random() % 4) { /* often a payload of the right size */
                n = 9 + (type == B2H_START       ? B2H_START_BYTES
                         : type == B2H_REFERENCE ? B2H_REFERENCE_HEAD + 4 * (next_random() % 12)
                         : type == B2H_HELLO     ? B2H_HELLO_BYTES
                         : type == B2H_ARM       ? B2H_ARM_BYTES
                                                 : 0);
            }
            for (j = 0; j < n; ++j) bytes[j] = (uint8_t)next_random();
            if ((op % 4 == 1 || op % 4 == 2) && n >= 9) {
                bytes[0] = next_random() % 8 ? type : bytes[0]; /* a known type, often */
                if (next_random() % 2) memset(bytes + 2, 0, 7); /* a sequence near the window, often */
                if (bytes[0] == B2H_REFERENCE && n >= 9 + B2H_REFERENCE_HEAD) {
                    b2h_put_u16(b2h_put_u32(b2h_put_u64(bytes + 9, next_random() % 2 ? 0 : next_random() % 64), 1000),
                                (uint16_t)((n - 9 - B2H_REFERENCE_HEAD) / 4));
                }
                if (bytes[0] == B2H_START && n >= 9 + B2H_START_BYTES && next_random() % 2) {
                    b2h_put_u64(b2h_put_u32(bytes + 9, 1 + next_random() % 8), next_random() % 100);
                }
            }
            input[size] = op;
            input[size + 1] = (uint8_t)n;
            input[size + 2] = (uint8_t)(n >> 8);
            size += 3 + n;
        }
        LLVMFuzzerTestOneInput(input, size);
        inputs++;
    }
    printf("fuzz: %lu inputs in %.0f s of CPU (%lu ticks in a running session), no crash and no sanitizer "
           "report\n", inputs, seconds, started);
    return 0;
}
#endif
