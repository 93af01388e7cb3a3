/* Time per call of the C rig (make bench; benchmarks/rig_c_timing.py runs it): a running
 * session with the exported HHC, fed one 10-sample REFERENCE block every 10 ticks as the host
 * does. Prints the median, mean, 99.9th percentile and maximum in ns for: tick (with its telemetry
 * flush every 10th), a keyed REFERENCE block, a datagram of another sender (no HMAC) and
 * garbage (framing only). Built with INTERACTIVE_DIR (an exported interactive step), also the
 * tick of an interactive session: CONFIGURE with the case's vector, the knob turning at a
 * constant speed, a STATUS_REQUEST heartbeat every 10 ticks (not timed). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "b2h_rig.h"
#include "mac.h"
#include "wire.h"

#define CALLS 200000
static b2h_rig rig;
static double tick_ns[CALLS], block_ns[CALLS / 10];
static const uint8_t KEY[] = "benchmark-key-0123456789";
static const b2h_address HOST = {0x0A000002u, 50000}, STRANGER = {0x0A000063u, 4000};

static double ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e9 + t.tv_nsec;
}

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static void report(const char *name, double *samples, int n) {
    double sum = 0.0;
    int i;
    for (i = 0; i < n; ++i) sum += samples[i];
    qsort(samples, (size_t)n, sizeof *samples, by_value);
    printf("%-24s p50 %6.0f ns  mean %6.0f ns  p99.9 %7.0f ns  max %8.0f ns  (%d calls)\n", name, samples[n / 2],
           sum / n, samples[(int)(0.999 * n)], samples[n - 1], n);
}

static uint32_t session = 77;
static uint64_t sequence;
static b2h_mac *key, *session_key;

static size_t packet(b2h_mac *k, uint8_t type, const uint8_t *payload, size_t len, uint8_t *out) {
    size_t n = b2h_frame(out, type, session, ++sequence, payload, len);
    b2h_mac_compute(k, out, n, out + n);
    return n + B2H_TAG_BYTES;
}

static size_t block(uint64_t first, uint8_t *out) {
    uint8_t payload[B2H_REFERENCE_HEAD + 40], *p = b2h_put_u16(b2h_put_u32(b2h_put_u64(payload, first), 1000), 10);
    int i;
    for (i = 0; i < 10; ++i) p = b2h_put_f32(p, 100.0f + (float)(first % 500) * 0.2f);
    return packet(session_key, B2H_REFERENCE, payload, sizeof payload, out);
}

static void drain(uint8_t *answer) {
    uint8_t buffer[B2H_MAX_OUTGOING];
    b2h_address to;
    size_t n;
    while ((n = b2h_rig_next_outgoing(&rig, buffer, sizeof buffer, &to)) != 0)
        if (answer != NULL) memcpy(answer, buffer, n);
}

/* HELLO, ARM and the session key: the session `session`, opened at `now`. */
static void open_session(uint64_t nonce, double now) {
    uint8_t d[B2H_MAX_DATAGRAM], answer[B2H_MAX_OUTGOING], label[32];
    uint64_t challenge;
    size_t n;
    b2h_put_u32(b2h_put_u64(d + 200, nonce), 1000);
    n = packet(key, B2H_HELLO, d + 200, B2H_HELLO_BYTES, d);
    b2h_rig_on_datagram(&rig, d, n, &HOST, now);
    drain(answer);
    challenge = b2h_get_u64(answer + B2H_HEADER_BYTES + 8);
    b2h_put_u64(b2h_put_u64(b2h_put_u64(b2h_put_u32(d + 200, 1000), nonce), challenge), 0);
    n = packet(key, B2H_ARM, d + 200, B2H_ARM_BYTES, d);
    b2h_rig_on_datagram(&rig, d, n, &HOST, now);
    drain(NULL);
    memcpy(label, "B2H2 session", 12);
    b2h_put_u64(b2h_put_u64(b2h_put_u32(label + 12, session), nonce), challenge);
    b2h_mac_compute(key, label, 32, label);
    b2h_mac_set_key(session_key, label, 32);
}

#ifdef B2H_INTERACTIVE
static void interactive_ticks(double now) {
    static b2h_interactive defaults;
    uint8_t d[B2H_MAX_DATAGRAM], payload[B2H_CONFIGURE_HEAD + 8 * B2H_PARAMETER_SIZE], *p = payload;
    double measured = 80.0, omega = 2.0 * 3.14159265358979 * 4.0 / 20.0, t0; /* 4 turns in 20 s */
    b2h_rig_state state;
    size_t n;
    int k, i;
    b2h_interactive_init(&defaults); /* the case's own vector */
    *p++ = B2H_INTERACTIVE_MODE;
    *p++ = 0;
    p = b2h_put_u32(b2h_put_u16(p, B2H_PARAMETER_SIZE), B2H_PARAMETER_LAYOUT);
    for (i = 0; i < B2H_PARAMETER_SIZE; ++i) {
        uint64_t bits;
        memcpy(&bits, &defaults.p[i], sizeof bits);
        p = b2h_put_u64(p, bits);
    }
    session = 78;
    open_session(6, now);
    n = packet(session_key, B2H_CONFIGURE, payload, sizeof payload, d);
    b2h_rig_on_datagram(&rig, d, n, &HOST, now);
    b2h_put_u64(b2h_put_u32(payload, 1), 0);
    n = packet(session_key, B2H_START, payload, B2H_START_BYTES, d);
    b2h_rig_on_datagram(&rig, d, n, &HOST, now);
    drain(NULL);
    for (k = 0; k < CALLS; ++k, now += 1e-3) {
        if (k % 10 == 0) {
            n = packet(session_key, B2H_STATUS_REQUEST, NULL, 0, d);
            b2h_rig_on_datagram(&rig, d, n, &HOST, now);
        }
        t0 = ns();
        b2h_rig_tick(&rig, now, omega * 1e-3 * (k % 20000), measured, 30.0);
        tick_ns[k] = ns() - t0;
        drain(NULL);
    }
    b2h_rig_get_state(&rig, &state);
    if (!state.running || !state.interactive) {
        fprintf(stderr, "the interactive session stopped (reason %d): no timings\n", state.reason);
        exit(1);
    }
    report(B2H_INTERACTIVE_MODE == 1 ? "tick (interactive needle)" : "tick (interactive syringe)", tick_ns, CALLS);
}
#endif

int main(void) {
    static uint8_t blocks[CALLS / 10 + 4][B2H_MAX_DATAGRAM];
    static size_t lengths[CALLS / 10 + 4];
    uint8_t d[B2H_MAX_DATAGRAM];
    size_t n;
    double t0, now = 0.0, measured = 20.0, duty;
    int k;
    b2h_rig_state state;
    if (b2h_rig_init(&rig, KEY, sizeof KEY - 1, NULL, NULL) != B2H_OK) return 1;
    key = b2h_mac_new();
    session_key = b2h_mac_new();
    b2h_mac_set_key(key, KEY, sizeof KEY - 1);
    open_session(5, now);
    b2h_put_u64(b2h_put_u32(d + 200, 30), 0);
    n = packet(session_key, B2H_START, d + 200, B2H_START_BYTES, d); /* numbered before the blocks */
    for (k = 0; k < CALLS / 10 + 4; ++k) lengths[k] = block(10 * (uint64_t)k, blocks[k]);
    for (k = 0; k < 3; ++k) b2h_rig_on_datagram(&rig, blocks[k], lengths[k], &HOST, now);
    b2h_rig_on_datagram(&rig, d, n, &HOST, now);
    drain(NULL);

    for (k = 0; k < CALLS; ++k, now += 1e-3) { /* the 1 kHz loop's calls, each timed */
        if (k % 10 == 0) {
            t0 = ns();
            b2h_rig_on_datagram(&rig, blocks[k / 10 + 3], lengths[k / 10 + 3], &HOST, now);
            block_ns[k / 10] = ns() - t0;
        }
        t0 = ns();
        duty = b2h_rig_tick(&rig, now, 0.0, measured, 30.0);
        tick_ns[k] = ns() - t0;
        measured += 0.3 * (20.0 + 260.0 * duty - measured);
        drain(NULL);
    }
    b2h_rig_get_state(&rig, &state);
    if (!state.running) {
        fprintf(stderr, "the session stopped (reason %d): the timings would not be of a stream\n", state.reason);
        return 1;
    }
    report("tick (HHC, telemetry)", tick_ns, CALLS);
    report("REFERENCE block (HMAC)", block_ns, CALLS / 10);
    for (k = 0; k < CALLS; ++k) { /* refused before any HMAC: another sender, then garbage */
        t0 = ns();
        b2h_rig_on_datagram(&rig, blocks[0], lengths[0], &STRANGER, now);
        tick_ns[k] = ns() - t0;
    }
    report("other sender (no HMAC)", tick_ns, CALLS);
    memset(d, 0xA5, 80);
    for (k = 0; k < CALLS; ++k) {
        t0 = ns();
        b2h_rig_on_datagram(&rig, d, 80, &STRANGER, now);
        tick_ns[k] = ns() - t0;
    }
    report("garbage (framing only)", tick_ns, CALLS);
#ifdef B2H_INTERACTIVE
    n = packet(session_key, B2H_STOP, NULL, 0, d); /* the prescribed session ends; an interactive one opens */
    b2h_rig_on_datagram(&rig, d, n, &HOST, now);
    b2h_rig_tick(&rig, now, 0.0, 20.0, 30.0);
    drain(NULL);
    interactive_ticks(now + 3.0);
#endif
    b2h_rig_release(&rig);
    return 0;
}
