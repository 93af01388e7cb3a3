/* The C rig on its own, built with AddressSanitizer and UBSan (make check): a stream with the
 * exported HHC, the watchdog, and a fuzz of a million datagrams (garbage, framed, keyed, and
 * valid ones with one byte flipped), checking that every call stays in bounds, the duty in
 * [0, 1] and every outgoing datagram well framed. Behaviour against the Python rig is
 * tested byte for byte in tests/test_rig_c.py; this program is for memory and UB. */
#include <math.h>
#include <openssl/crypto.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "b2h_rig.h"
#include "mac.h"
#include "wire.h"

static int failures;
#define CHECK(condition)                                                                  \
    do {                                                                                  \
        if (!(condition)) {                                                               \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #condition); \
            failures++;                                                                   \
        }                                                                                 \
    } while (0)

static const uint8_t KEY[] = "test-key-0123456789abcdef";
static const uint8_t SECRET[32] = {1, 2, 3};
static const b2h_address HOST = {0x0A000002u, 50000};
static b2h_rig rig; /* about 90 kB: static, as a real-time program would keep it */

/* libcrypto's allocations, counted to report what one HMAC costs (docs/rig-target.md). */
static unsigned long allocations;
static void *counting_malloc(size_t n, const char *file, int line) {
    (void)file, (void)line;
    allocations++;
    return malloc(n);
}
static void *counting_realloc(void *p, size_t n, const char *file, int line) {
    (void)file, (void)line;
    allocations++;
    return realloc(p, n);
}
static void counting_free(void *p, const char *file, int line) {
    (void)file, (void)line;
    free(p);
}

typedef struct {
    b2h_mac *key, *session_key;
    uint32_t session;
    uint64_t sequence, nonce;
} host;

static size_t packet(const host *h, b2h_mac *key, uint8_t type, const uint8_t *payload, size_t len, uint64_t sequence,
                     uint8_t *out) {
    size_t n = b2h_frame(out, type, h->session, sequence, payload, len);
    CHECK(b2h_mac_compute(key, out, n, out + n));
    return n + B2H_TAG_BYTES;
}

static void send_host(host *h, int pre_session, uint8_t type, const uint8_t *payload, size_t len, double now) {
    uint8_t datagram[B2H_MAX_DATAGRAM];
    size_t n = packet(h, pre_session ? h->key : h->session_key, type, payload, len, ++h->sequence, datagram);
    b2h_rig_on_datagram(&rig, datagram, n, &HOST, now);
}

/* Every waiting datagram: well framed; the last of `type` copied to last (if any). Returns how many of `type`. */
static int drain(uint8_t type, uint8_t *last) {
    uint8_t buffer[B2H_MAX_OUTGOING];
    b2h_address to;
    b2h_packet p;
    size_t n;
    int count = 0;
    while ((n = b2h_rig_next_outgoing(&rig, buffer, sizeof buffer, &to)) != 0) {
        CHECK(b2h_peek(buffer, n, &p));
        if (p.type == type) {
            count++;
            if (last != NULL) memcpy(last, buffer, n);
        }
    }
    return count;
}

static void send_block(host *h, uint64_t first, float torque, double now) {
    uint8_t payload[B2H_REFERENCE_HEAD + 4 * 10], *p = b2h_put_u16(b2h_put_u32(b2h_put_u64(payload, first), 1000), 10);
    int i;
    for (i = 0; i < 10; ++i) p = b2h_put_f32(p, torque);
    send_host(h, 0, B2H_REFERENCE, payload, sizeof payload, now);
}

/* HELLO, CHALLENGE, ARM, STATUS armed: the host's session key set. */
static void handshake(host *h, double now) {
    uint8_t payload[B2H_ARM_BYTES], answer[B2H_MAX_OUTGOING], label[32];
    uint64_t challenge;
    b2h_put_u32(b2h_put_u64(payload, h->nonce), 1000);
    send_host(h, 1, B2H_HELLO, payload, B2H_HELLO_BYTES, now);
    CHECK(drain(B2H_CHALLENGE, answer) == 1);
    challenge = b2h_get_u64(answer + B2H_HEADER_BYTES + 8);
    b2h_put_u64(b2h_put_u64(b2h_put_u64(b2h_put_u32(payload, 1000), h->nonce), challenge), 0);
    send_host(h, 1, B2H_ARM, payload, B2H_ARM_BYTES, now);
    CHECK(drain(B2H_STATUS, answer) == 1 && answer[B2H_HEADER_BYTES] == 1);
    memcpy(label, "B2H2 session", 12);
    b2h_put_u64(b2h_put_u64(b2h_put_u32(label + 12, h->session), h->nonce), challenge);
    CHECK(b2h_mac_compute(h->key, label, 32, label) && b2h_mac_set_key(h->session_key, label, 32));
}

static void start(host *h, uint32_t lead, uint64_t samples, double now) {
    uint8_t payload[B2H_START_BYTES];
    b2h_put_u64(b2h_put_u32(payload, lead), samples);
    send_host(h, 0, B2H_START, payload, sizeof payload, now);
}

static host new_host(uint32_t session, uint64_t nonce) {
    host h;
    h.key = b2h_mac_new();
    h.session_key = b2h_mac_new();
    CHECK(h.key != NULL && h.session_key != NULL && b2h_mac_set_key(h.key, KEY, sizeof KEY - 1));
    h.session = session;
    h.sequence = 0;
    h.nonce = nonce;
    return h;
}

static void test_a_stream_with_the_hhc_ends_after_its_samples(void) {
    host h = new_host(7, 11);
    uint8_t last[B2H_MAX_OUTGOING];
    double now = 0.0, measured = 20.0, duty, highest = 0.0;
    int k, telemetry = 0, ended = 0;
    b2h_rig_state state;
    handshake(&h, now);
    for (k = 0; k < 30; k += 10) send_block(&h, (uint64_t)k, 150.0f, now);
    start(&h, 30, 200, now);
    CHECK(drain(B2H_STATUS, last) == 1 && last[B2H_HEADER_BYTES + 1] == 1); /* running */
    for (k = 0; k < 260; ++k, now += 1e-3) {
        if (k % 10 == 0 && k + 30 < 200) send_block(&h, (uint64_t)k + 30, 150.0f, now);
        duty = b2h_rig_tick(&rig, now, 0.0, measured, 25.0);
        CHECK(duty >= 0.0 && duty <= 1.0);
        highest = duty > highest ? duty : highest;
        measured += 0.3 * (20.0 + 260.0 * duty - measured);
        telemetry += drain(B2H_TELEMETRY, NULL);
        if (!ended) {
            b2h_rig_get_state(&rig, &state);
            ended = !state.armed;
        }
    }
    b2h_rig_get_state(&rig, &state);
    CHECK(ended && state.reason == B2H_REASON_END && state.sample == 200);
    CHECK(telemetry == 20 && highest > 0.1);
    b2h_mac_free(h.key);
    b2h_mac_free(h.session_key);
}

static void test_the_watchdog_trips_41_periods_after_the_last_block(void) {
    host h = new_host(8, 12);
    double now = 10.0;
    int k, zero_at = -1;
    b2h_rig_state state;
    handshake(&h, now);
    for (k = 0; k < 40; k += 10) send_block(&h, (uint64_t)k, 100.0f, now);
    start(&h, 30, 0, now);
    drain(0, NULL);
    for (k = 0; k < 100 && zero_at < 0; ++k) {
        if (b2h_rig_tick(&rig, now + k * 1e-3, 0.0, 50.0, NAN) == 0.0) zero_at = k;
        drain(0, NULL);
    }
    b2h_rig_get_state(&rig, &state);
    CHECK(zero_at == 41 && !state.armed && state.reason == B2H_REASON_WATCHDOG);
    b2h_mac_free(h.key);
    b2h_mac_free(h.session_key);
}

static uint64_t prng = 0x9E3779B97F4A7C15u;
static uint64_t next_random(void) { /* xorshift64: reproducible, no libc state */
    prng ^= prng << 13;
    prng ^= prng >> 7;
    prng ^= prng << 17;
    return prng;
}

static void test_a_million_datagrams_stay_in_bounds(void) {
    host h = new_host(9, 13);
    uint8_t datagram[B2H_MAX_DATAGRAM + 100], payload[B2H_MAX_DATAGRAM];
    double now = 20.0, duty;
    long i;
    size_t n, j, len;
    handshake(&h, now);
    for (i = 0; i < 1000000; ++i) {
        unsigned kind = (unsigned)(next_random() % 4);
        len = (size_t)(next_random() % 80);
        for (j = 0; j < len; ++j) payload[j] = (uint8_t)next_random();
        if (kind == 0) { /* garbage of any length, up to past the datagram limit */
            n = (size_t)(next_random() % sizeof datagram);
            for (j = 0; j < n; ++j) datagram[j] = (uint8_t)next_random();
        } else {
            uint8_t type = (uint8_t)(next_random() % 20);
            b2h_mac *key = kind == 1 ? h.key : h.session_key;
            if (type == B2H_REFERENCE && len >= B2H_REFERENCE_HEAD) { /* often close to valid */
                b2h_put_u16(b2h_put_u32(b2h_put_u64(payload, next_random() % 3000), 1000),
                            (uint16_t)((len - B2H_REFERENCE_HEAD) / 4));
                len = B2H_REFERENCE_HEAD + 4 * ((len - B2H_REFERENCE_HEAD) / 4);
            }
            n = packet(&h, key, type, payload, len, next_random() % 200, datagram);
            if (kind == 3) datagram[next_random() % n] ^= (uint8_t)(1u << (next_random() % 8));
        }
        b2h_rig_on_datagram(&rig, datagram, n, next_random() % 8 ? &HOST : &(b2h_address){1, 2}, now);
        if (next_random() % 4 == 0) {
            now += 1e-3;
            duty = b2h_rig_tick(&rig, now, 0.0, (double)(next_random() % 400), NAN);
            CHECK(duty >= 0.0 && duty <= 1.0);
        }
        drain(0, NULL);
    }
    b2h_mac_free(h.key);
    b2h_mac_free(h.session_key);
}

static void report_allocations(void) {
    host h = new_host(10, 14);
    unsigned long before;
    int k;
    b2h_rig_tick(&rig, 100.0, 0.0, 20.0, NAN); /* ends any session left by the fuzz */
    b2h_rig_tick(&rig, 103.0, 0.0, 20.0, NAN);
    drain(0, NULL);
    handshake(&h, 104.0);
    for (k = 0; k < 30; k += 10) send_block(&h, (uint64_t)k, 150.0f, 104.0);
    start(&h, 30, 0, 104.0);
    drain(0, NULL);
    before = allocations;
    b2h_rig_tick(&rig, 104.001, 0.0, 20.0, NAN); /* a tick that sends nothing */
    CHECK(allocations == before && drain(0, NULL) == 0);
    before = allocations;
    for (k = 0; k < 100; ++k) send_block(&h, 40 + 10 * (uint64_t)k, 150.0f, 104.001);
    printf("libcrypto allocations per keyed datagram: %.1f\n", (allocations - before) / 100.0);
    CHECK(allocations == before); /* the HMAC copies precomputed states: nothing to allocate */
    b2h_mac_free(h.key);
    b2h_mac_free(h.session_key);
}

int main(void) {
    b2h_rig_config config;
    CHECK(CRYPTO_set_mem_functions(counting_malloc, counting_realloc, counting_free) == 1);
    b2h_rig_default_config(&config);
    CHECK(b2h_rig_init(&rig, KEY, 15, SECRET, NULL) == B2H_BAD_KEY); /* "Datagram": K is at least 16 bytes */
    config.torque_min_Nmm = 400.0;
    CHECK(b2h_rig_init(&rig, KEY, sizeof KEY - 1, SECRET, &config) == B2H_BAD_ARGUMENT);
    CHECK(b2h_rig_init(&rig, KEY, sizeof KEY - 1, SECRET, NULL) == B2H_OK);
    test_a_stream_with_the_hhc_ends_after_its_samples();
    test_the_watchdog_trips_41_periods_after_the_last_block();
    test_a_million_datagrams_stay_in_bounds();
    report_allocations();
    b2h_rig_release(&rig);
    if (failures) {
        printf("%d checks failed\n", failures);
        return 1;
    }
    printf("all passed\n");
    return 0;
}
