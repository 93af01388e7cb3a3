/* The rig's protocol logic: bio2haptic/rig/core.py (RigCore) line for line, on fixed storage.
 * Section names in comments refer to docs/rig-protocol.md. */
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "b2h_rig.h"
#include "interactive_mode.h"
#include "mac.h"
#include "wire.h"

#define SETUP_TIMEOUT_S 2.0      /* "Sequence" 5: an armed session not started within 2 s is closed */
#define CHALLENGE_LIFETIME_S 1.0 /* "Sequence" 1: epoch = floor(t / 1 s); this epoch's and the previous one's */
#define NONCE_MEMORY_S 2.0       /* "Sequence" 2: a host nonce of an ARM accepted in the last 2 s is refused */
#define CHALLENGES_PER_TICK 4    /* "Sequence" 1: at most 4 HELLOs answered per period */
#define SESSION_LABEL "B2H2 session" /* "Datagram": the session key's 12-byte label */
#define SESSION_LABEL_BYTES 12
#define KEY_MIN_BYTES 16   /* "Datagram": K is at least 16 bytes */
#define KEY_MAX_BYTES 4096 /* "The key": at most 4096 bytes */

/* Python's max(a, b) and min(a, b), which core.py clamps with: the first argument on a tie. */
static double py_max(double a, double b) { return b > a ? b : a; }
static double py_min(double a, double b) { return b < a ? b : a; }

static int same_address(const b2h_address *a, const b2h_address *b) {
    return a->ipv4 == b->ipv4 && a->port == b->port;
}

/* ---- sending ------------------------------------------------------------------------------ */

/* Frame, tag and queue one datagram. A full queue (the loop did not drain it) loses the new one. */
static void send_packet(b2h_rig *rig, b2h_mac *key, uint8_t type, uint32_t session, uint64_t sequence,
                        const uint8_t *payload, size_t len, const b2h_address *to) {
    b2h_outgoing *slot;
    size_t body;
    if (rig->out_count == B2H_OUTBOX) {
        rig->counters.outgoing_dropped++;
        return;
    }
    slot = &rig->outbox[(rig->out_head + rig->out_count) % B2H_OUTBOX];
    body = b2h_frame(slot->data, type, session, sequence, payload, len);
    if (!b2h_mac_compute(key, slot->data, body, slot->data + body)) {
        rig->counters.outgoing_dropped++;
        return;
    }
    slot->len = body + B2H_TAG_BYTES;
    slot->to = *to;
    rig->out_count++;
}

static void session_send(b2h_rig *rig, uint8_t type, const uint8_t *payload, size_t len) {
    b2h_session *s = &rig->session;
    s->sequence++;
    send_packet(rig, s->key, type, s->id, s->sequence, payload, len, &s->peer);
}

static void send_status(b2h_rig *rig, int armed, int running, int reason) {
    const b2h_rig_counters *c = &rig->counters;
    uint8_t payload[B2H_STATUS_BYTES], *p = payload;
    *p++ = (uint8_t)armed;
    *p++ = (uint8_t)running;
    p = b2h_put_u16(p, (uint16_t)reason);
    p = b2h_put_u32(p, (uint32_t)c->dropped_auth); /* "Packet types": the counters wrap at 2^32 */
    p = b2h_put_u32(p, (uint32_t)c->dropped_replay);
    p = b2h_put_u32(p, (uint32_t)c->dropped_malformed);
    p = b2h_put_u32(p, (uint32_t)c->dropped_other);
    p = b2h_put_u64(p, rig->session.sample);
    b2h_put_u16(p, rig->session.port);
    session_send(rig, B2H_STATUS, payload, sizeof payload);
}

static void flush_telemetry(b2h_rig *rig) {
    b2h_session *s = &rig->session;
    uint8_t payload[B2H_TELEMETRY_HEAD + B2H_TELEMETRY_EVERY * B2H_INTERACTIVE_RECORD_BYTES];
    uint8_t *p = payload + B2H_TELEMETRY_HEAD;
    uint16_t block_flags = 0;
    size_t i;
    for (i = 0; i < s->telemetry_count; ++i) {
        const b2h_record *r = &s->telemetry[i];
        p = b2h_put_f32(p, r->measured_Nmm);
        p = b2h_put_f32(p, r->duty);
        p = b2h_put_f32(p, r->reference_Nmm);
        p = b2h_put_f32(p, r->coil_C);
        p = b2h_put_u16(p, r->flags);
        if (s->interactive) { /* "Interactive mode": the knob's motion and the tissue's answer */
            p = b2h_put_f32(p, r->theta_rad);
            p = b2h_put_f32(p, r->omega_rad_s);
            p = b2h_put_f32(p, r->depth);
            p = b2h_put_f32(p, r->signal);
            p = b2h_put_u16(p, r->phase);
        }
        block_flags |= r->flags;
    }
    b2h_put_u16(b2h_put_u16(b2h_put_u64(payload, s->telemetry_first), (uint16_t)s->telemetry_count), block_flags);
    session_send(rig, s->interactive ? B2H_INTERACTIVE_TELEMETRY : B2H_TELEMETRY, payload, (size_t)(p - payload));
    s->telemetry_first += s->telemetry_count;
    s->telemetry_count = 0;
}

/* Flush telemetry, say why in a last STATUS, forget the session: zero duty from now on. */
static void end_session(b2h_rig *rig, int reason) {
    b2h_session *s = &rig->session;
    if (s->telemetry_count) flush_telemetry(rig);
    s->running = 0;
    rig->reason = reason;
    send_status(rig, 0, 0, reason);
    s->open = 0;
    if (rig->config.close_channel != NULL && s->port) rig->config.close_channel(rig->config.channel_context);
}

/* ---- the handshake ------------------------------------------------------------------------ */

static int64_t epoch_of(double now_s) {
    double epoch = floor(now_s / CHALLENGE_LIFETIME_S);
    return fabs(epoch) < 9.0e18 ? (int64_t)epoch : 0; /* a clock that is not finite has no epoch */
}

/* "Sequence" 1: c = first 8 bytes of HMAC-SHA256(R, S || n_h || epoch || peer IPv4 || peer port): an
 * ARM counts only from the address its HELLO came from. 0 if libcrypto fails: then no challenge goes
 * out, and an ARM is refused unless it carries that 0 (a 2^-64 chance). */
static int challenge_of(b2h_rig *rig, uint32_t session, uint64_t host_nonce, int64_t epoch, const b2h_address *peer,
                        uint64_t *challenge) {
    uint8_t message[26], digest[B2H_MAC_BYTES];
    b2h_put_u16(b2h_put_u32(b2h_put_u64(b2h_put_u64(b2h_put_u32(message, session), host_nonce), (uint64_t)epoch),
                            peer->ipv4), peer->port);
    if (!b2h_mac_compute(rig->secret, message, sizeof message, digest)) return 0;
    *challenge = b2h_get_u64(digest);
    return 1;
}

/* "Datagram": Ks = HMAC-SHA256(K, "B2H2 session" || session || host nonce || challenge). */
static int set_session_key(b2h_rig *rig, uint32_t session, uint64_t host_nonce, uint64_t challenge) {
    uint8_t message[SESSION_LABEL_BYTES + 20], key[B2H_MAC_BYTES];
    int ok;
    memcpy(message, SESSION_LABEL, SESSION_LABEL_BYTES);
    b2h_put_u64(b2h_put_u64(b2h_put_u32(message + SESSION_LABEL_BYTES, session), host_nonce), challenge);
    ok = b2h_mac_compute(rig->key, message, sizeof message, key) && b2h_mac_set_key(rig->session.key, key, sizeof key);
    memset(key, 0, sizeof key);
    return ok;
}

static void on_hello(b2h_rig *rig, const b2h_packet *packet, const b2h_address *sender, double now_s) {
    uint8_t payload[B2H_CHALLENGE_BYTES];
    uint64_t host_nonce, challenge;
    if (packet->payload_len != B2H_HELLO_BYTES || b2h_get_u32(packet->payload + 8) != rig->period_us) {
        rig->counters.dropped_malformed++;
        return;
    }
    rig->challenges_left--;
    host_nonce = b2h_get_u64(packet->payload);
    if (!challenge_of(rig, packet->session, host_nonce, epoch_of(now_s), sender, &challenge)) {
        rig->counters.outgoing_dropped++;
        return;
    }
    rig->sequence++;
    b2h_put_u64(b2h_put_u64(payload, host_nonce), challenge);
    send_packet(rig, rig->key, B2H_CHALLENGE, packet->session, rig->sequence, payload, sizeof payload, sender);
}

/* Whether host_nonce was used by an ARM accepted in the last 2 s; else the index of a free slot
 * in *free_slot (-1 if none: then the ARM is refused, the rig never forgets a live nonce). */
static int nonce_used(b2h_rig *rig, uint64_t host_nonce, double now_s, int *free_slot) {
    int i;
    *free_slot = -1;
    for (i = 0; i < B2H_USED_NONCES; ++i) {
        if (rig->used[i].until_s > now_s) {
            if (rig->used[i].nonce == host_nonce) return 1;
        } else if (*free_slot < 0) {
            *free_slot = i;
        }
    }
    return 0;
}

static void open_session(b2h_rig *rig, const b2h_packet *packet, const b2h_address *sender, uint64_t first,
                         double now_s) {
    b2h_session *s = &rig->session;
    s->open = 1;
    s->running = 0;
    s->ending = -1;
    s->id = packet->session;
    s->peer = *sender;
    s->window.highest = packet->sequence; /* the ARM's number: the session's first */
    s->window.seen = 1;
    s->sample = first;
    s->opened_s = now_s;
    s->has_end = 0;
    s->end = 0;
    memset(s->stored, 0, sizeof s->stored); /* bounded: 16 kB once per session */
    s->last_reference_Nmm = rig->config.torque_min_Nmm;
    s->last_useful_s = 0.0;
    s->gap_samples = 0;
    s->sequence = 0;
    s->telemetry_count = 0;
    s->telemetry_first = first;
    s->interactive = 0;
    s->angle_started = 0;
    s->port = rig->config.open_channel != NULL ? rig->config.open_channel(rig->config.channel_context, sender) : 0;
    rig->reason = B2H_REASON_OK;
    rig->config.controller.reset(rig->config.controller.state);
    send_status(rig, 1, 0, rig->reason);
}

static void on_arm(b2h_rig *rig, const b2h_packet *packet, const b2h_address *sender, double now_s) {
    const uint8_t *p = packet->payload;
    uint64_t host_nonce, challenge, first, current = 0, previous = 0;
    int64_t epoch;
    int fresh, slot;
    if (packet->payload_len != B2H_ARM_BYTES || b2h_get_u32(p) != rig->period_us
        || b2h_get_u64(p + 20) > B2H_MAX_SAMPLE_INDEX) {
        rig->counters.dropped_malformed++;
        return;
    }
    host_nonce = b2h_get_u64(p + 4);
    challenge = b2h_get_u64(p + 12);
    first = b2h_get_u64(p + 20);
    epoch = epoch_of(now_s);
    fresh = (challenge_of(rig, packet->session, host_nonce, epoch, sender, &current) && challenge == current)
            || (challenge_of(rig, packet->session, host_nonce, epoch - 1, sender, &previous) && challenge == previous);
    if (!fresh || nonce_used(rig, host_nonce, now_s, &slot) || slot < 0) { /* recorded from an earlier session */
        rig->counters.dropped_replay++;
        return;
    }
    if (!set_session_key(rig, packet->session, host_nonce, challenge)) {
        rig->counters.dropped_auth++; /* libcrypto failed: refused as if it did not verify */
        return;
    }
    rig->used[slot].nonce = host_nonce;
    rig->used[slot].until_s = now_s + NONCE_MEMORY_S;
    open_session(rig, packet, sender, first, now_s);
}

/* ---- in a session ------------------------------------------------------------------------- */

/* The payload's fields valid for its type ("Packet types")? */
static int valid_payload(const b2h_rig *rig, const b2h_packet *packet) {
    const uint8_t *p = packet->payload;
    size_t i, count;
    if (packet->type == B2H_STOP || packet->type == B2H_STATUS_REQUEST) return packet->payload_len == 0;
    if (packet->type == B2H_CONFIGURE) { /* framing only: the values are the step's to judge */
        if (packet->payload_len < B2H_CONFIGURE_HEAD || p[1] != 0) return 0;
        count = b2h_get_u16(p + 2);
        return count != 0 && packet->payload_len == B2H_CONFIGURE_HEAD + 8 * count;
    }
    if (packet->type == B2H_START) {
        uint32_t lead;
        if (packet->payload_len != B2H_START_BYTES) return 0;
        lead = b2h_get_u32(p);
        return lead >= 1 && lead <= B2H_REFERENCE_WINDOW && b2h_get_u64(p + 4) <= B2H_MAX_SAMPLE_INDEX;
    }
    if (packet->payload_len < B2H_REFERENCE_HEAD) return 0;
    count = b2h_get_u16(p + 12);
    if (count == 0 || packet->payload_len != B2H_REFERENCE_HEAD + 4 * count || b2h_get_u64(p) > B2H_MAX_SAMPLE_INDEX
        || b2h_get_u32(p + 8) != rig->period_us)
        return 0;
    for (i = 0; i < count; ++i)
        if (!isfinite(b2h_get_f32(p + B2H_REFERENCE_HEAD + 4 * i))) return 0;
    return 1;
}

/* RFC 4303, section 3.4.3: each number once, within 64 of the highest accepted. */
static int window_accept(b2h_window *w, uint64_t sequence) {
    uint64_t offset;
    if (sequence > w->highest) {
        uint64_t shift = sequence - w->highest;
        w->seen = shift < 64 ? (w->seen << shift) | 1 : 1;
        w->highest = sequence;
        return 1;
    }
    offset = w->highest - sequence;
    if (offset >= 64 || ((w->seen >> offset) & 1)) return 0;
    w->seen |= UINT64_C(1) << offset;
    return 1;
}

static int holds(const b2h_session *s, uint64_t index) {
    return s->stored[index % B2H_REFERENCE_WINDOW] == index + 1;
}

static void on_start(b2h_rig *rig, uint32_t lead, uint64_t length, double now_s) {
    b2h_session *s = &rig->session;
    uint32_t i;
    if (s->running) {
        send_status(rig, 1, 1, rig->reason);
        return;
    }
    for (i = 0; i < lead && !s->interactive; ++i) {
        if (!holds(s, s->sample + i)) { /* never run on references the rig has not received */
            send_status(rig, 1, 0, B2H_REASON_NO_LEAD);
            return;
        }
    }
    s->running = 1;
    s->last_useful_s = now_s;
    s->gap_samples = 0;
    s->has_end = length != 0;
    s->end = s->sample + length;
    send_status(rig, 1, 1, rig->reason);
}

static void on_reference(b2h_rig *rig, const uint8_t *p, double now_s) {
    b2h_session *s = &rig->session;
    uint64_t first = b2h_get_u64(p);
    size_t i, count = b2h_get_u16(p + 12);
    int useful = 0;
    for (i = 0; i < count; ++i) {
        uint64_t index = first + i;
        if (index >= s->sample && index - s->sample < B2H_REFERENCE_WINDOW) { /* past and far samples ignored */
            s->stored[index % B2H_REFERENCE_WINDOW] = index + 1;
            s->reference_Nmm[index % B2H_REFERENCE_WINDOW] = b2h_get_f32(p + B2H_REFERENCE_HEAD + 4 * i);
            useful = 1;
        }
    }
    if (useful) s->last_useful_s = now_s; /* only a block for the current or coming samples feeds the watchdog */
}

/* "Interactive mode": the step takes the vector, or the session ends at the next tick with the reason. */
static void on_configure(b2h_rig *rig, const uint8_t *payload, double now_s) {
    b2h_session *s = &rig->session;
    int reason = b2h_mode_configure(rig, payload);
    if (reason != 0) {
        s->ending = reason;
        return;
    }
    s->interactive = 1;
    s->last_useful_s = now_s;
    send_status(rig, 1, 0, rig->reason);
}

static void in_session(b2h_rig *rig, const b2h_packet *packet, const uint8_t *data, size_t len,
                       const b2h_address *sender, double now_s) {
    b2h_session *s = &rig->session;
    if (!s->open || packet->session != s->id || !same_address(sender, &s->peer)) {
        rig->counters.dropped_other++; /* cheap: no HMAC for traffic that is not the session's */
        return;
    }
    rig->counters.tags_checked++;
    if (!b2h_mac_verify(s->key, data, len)) {
        rig->counters.dropped_auth++;
        return;
    }
    if (!valid_payload(rig, packet)) { /* a malformed keyed packet does not advance the replay window */
        rig->counters.dropped_malformed++;
        return;
    }
    if (!window_accept(&s->window, packet->sequence)) {
        rig->counters.dropped_replay++;
        return;
    }
    if (s->interactive) s->last_useful_s = now_s; /* no references: any datagram of the host feeds the watchdog */
    switch (packet->type) {
    case B2H_CONFIGURE: on_configure(rig, packet->payload, now_s); break;
    case B2H_STOP: s->ending = B2H_REASON_STOPPED; break;
    case B2H_STATUS_REQUEST: send_status(rig, 1, s->running, rig->reason); break;
    case B2H_START: on_start(rig, b2h_get_u32(packet->payload), b2h_get_u64(packet->payload + 4), now_s); break;
    default: on_reference(rig, packet->payload, now_s); break;
    }
}

void b2h_rig_on_datagram(b2h_rig *rig, const uint8_t *data, size_t len, const b2h_address *sender, double now_s) {
    b2h_packet packet;
    if (!b2h_peek(data, len, &packet) || packet.type >= B2H_CHALLENGE) { /* the rig's own types never come in */
        rig->counters.dropped_malformed++;
    } else if (packet.type == B2H_HELLO || packet.type == B2H_ARM) {
        if (rig->session.open) { /* set up or running: never displaced, checked before any HMAC */
            rig->counters.dropped_other++;
        } else if (packet.type == B2H_HELLO && rig->challenges_left <= 0) {
            rig->counters.dropped_other++;
        } else if (++rig->counters.tags_checked, !b2h_mac_verify(rig->key, data, len)) {
            rig->counters.dropped_auth++;
        } else if (packet.type == B2H_HELLO) {
            on_hello(rig, &packet, sender, now_s);
        } else {
            on_arm(rig, &packet, sender, now_s);
        }
    } else {
        in_session(rig, &packet, data, len, sender, now_s);
    }
}

/* ---- one control period ------------------------------------------------------------------- */

/* A double as telemetry's float32 carries it: out of range is an infinity of the same sign
 * (converting an out-of-range double to float is undefined behaviour in C99, 6.3.1.5). */
static float to_float32(double value) {
    if (value > FLT_MAX) return INFINITY;
    if (value < -FLT_MAX) return -INFINITY;
    return (float)value;
}

/* "Interactive mode": theta from the encoder at the first running period, omega its backward
 * difference over one period (0 in the first); the step's HHC gives the duty. */
static double interactive_tick(b2h_rig *rig, double now_s, double angle_rad, double measured_Nmm) {
    b2h_session *s = &rig->session;
    b2h_interactive_sample sample;
    b2h_record *record;
    double theta, omega;
    if (now_s - s->last_useful_s > rig->config.watchdog_s) { /* the host went quiet: zero duty, session closed */
        if (s->telemetry_count) s->telemetry[s->telemetry_count - 1].flags |= B2H_FLAG_WATCHDOG;
        end_session(rig, B2H_REASON_WATCHDOG);
        return 0.0;
    }
    if (s->telemetry_count >= B2H_TELEMETRY_EVERY) flush_telemetry(rig);
    if (!s->angle_started) {
        s->angle_started = 1;
        s->angle_start_rad = s->angle_previous_rad = angle_rad;
    }
    theta = angle_rad - s->angle_start_rad;
    omega = (angle_rad - s->angle_previous_rad) / rig->config.period_s;
    s->angle_previous_rad = angle_rad;
    record = &s->telemetry[s->telemetry_count++];
    record->measured_Nmm = NAN; /* completed by the next tick */
    record->coil_C = NAN;
    if (b2h_mode_step(rig, theta, omega, measured_Nmm, &sample) != 0) { /* not finite: the safe duty, state kept */
        sample.duty = 0.0;
        sample.reference_Nmm = sample.depth = sample.signal = NAN;
        record->flags = B2H_FLAG_INVALID_INPUT;
        record->phase = 0xFFFF;
    } else {
        record->flags = 0;
        record->phase = (uint16_t)nearbyint(sample.phase);
    }
    record->duty = to_float32(sample.duty);
    record->reference_Nmm = to_float32(sample.reference_Nmm);
    record->theta_rad = to_float32(theta);
    record->omega_rad_s = to_float32(omega);
    record->depth = to_float32(sample.depth);
    record->signal = to_float32(sample.signal);
    s->sample++;
    if (s->has_end && s->sample == s->end) s->ending = B2H_REASON_END;
    return sample.duty;
}

double b2h_rig_tick(b2h_rig *rig, double now_s, double encoder_angle_rad, double measured_Nmm, double coil_C) {
    b2h_session *s = &rig->session;
    const b2h_rig_config *c = &rig->config;
    double requested, clamped, duty;
    int found, limited = 0, invalid = 0;
    uint16_t flags = 0;
    b2h_record *record;
    rig->counters.ticks++;
    rig->challenges_left = CHALLENGES_PER_TICK;
    if (s->open && s->telemetry_count) { /* this reading is what the previous sample's duty produced */
        s->telemetry[s->telemetry_count - 1].measured_Nmm = to_float32(measured_Nmm);
        s->telemetry[s->telemetry_count - 1].coil_C = to_float32(coil_C);
    } /* flushed below, once the watchdog could flag the record */
    if (s->open && s->ending >= 0) end_session(rig, s->ending);
    else if (s->open && !s->running && now_s - s->opened_s > SETUP_TIMEOUT_S) end_session(rig, B2H_REASON_SETUP_TIMEOUT);
    if (!s->open || !s->running) return 0.0;
    if (s->interactive) return interactive_tick(rig, now_s, encoder_angle_rad, measured_Nmm);

    found = holds(s, s->sample);
    requested = found ? (double)s->reference_Nmm[s->sample % B2H_REFERENCE_WINDOW] : 0.0;
    s->stored[s->sample % B2H_REFERENCE_WINDOW] = 0;
    s->gap_samples = found ? 0 : s->gap_samples + 1;
    if (now_s - s->last_useful_s > c->watchdog_s || (double)s->gap_samples * c->period_s > c->watchdog_s) {
        if (s->telemetry_count) s->telemetry[s->telemetry_count - 1].flags |= B2H_FLAG_WATCHDOG;
        end_session(rig, B2H_REASON_WATCHDOG); /* latched: the host must open a new session */
        return 0.0;
    }
    if (s->telemetry_count >= B2H_TELEMETRY_EVERY) flush_telemetry(rig);
    if (!found) {
        flags |= B2H_FLAG_HELD;
        requested = s->last_reference_Nmm;
    }
    clamped = py_min(py_max(requested, c->torque_min_Nmm), c->torque_max_Nmm);
    clamped = py_min(py_max(clamped, s->last_reference_Nmm - rig->slew_step_Nmm), s->last_reference_Nmm + rig->slew_step_Nmm);
    if (clamped != requested) flags |= B2H_FLAG_CLIPPED;
    duty = c->controller.step(c->controller.state, clamped, measured_Nmm, encoder_angle_rad, &limited, &invalid);
    flags |= (limited ? B2H_FLAG_LIMITED : 0) | (invalid ? B2H_FLAG_INVALID_INPUT : 0);
    s->last_reference_Nmm = clamped;
    record = &s->telemetry[s->telemetry_count++];
    record->measured_Nmm = NAN; /* completed by the next tick */
    record->duty = to_float32(duty);
    record->reference_Nmm = to_float32(clamped);
    record->coil_C = NAN;
    record->flags = flags;
    s->sample++;
    if (s->has_end && s->sample == s->end) s->ending = B2H_REASON_END; /* the next tick completes the last record */
    return duty;
}

size_t b2h_rig_next_outgoing(b2h_rig *rig, uint8_t *buffer, size_t size, b2h_address *to) {
    while (rig->out_count) {
        const b2h_outgoing *slot = &rig->outbox[rig->out_head];
        rig->out_head = (rig->out_head + 1) % B2H_OUTBOX;
        rig->out_count--;
        if (size < slot->len) {
            rig->counters.outgoing_dropped++;
            continue;
        }
        memcpy(buffer, slot->data, slot->len);
        *to = slot->to;
        return slot->len;
    }
    return 0;
}

/* ---- set-up ------------------------------------------------------------------------------- */

void b2h_rig_default_config(b2h_rig_config *config) {
    memset(config, 0, sizeof *config);
    config->period_s = 1e-3;
    config->watchdog_s = 0.040;
    config->torque_min_Nmm = 20.0;
    config->torque_max_Nmm = 300.0;
    config->slew_Nmm_s = 6000.0;
}

int b2h_rig_init(b2h_rig *rig, const uint8_t *key, size_t key_len, const uint8_t secret[32],
                 const b2h_rig_config *config) {
    uint8_t drawn[32];
    int i, ok;
    if (rig == NULL || key == NULL) return B2H_BAD_ARGUMENT;
    memset(rig, 0, sizeof *rig);
    if (config != NULL) rig->config = *config;
    else b2h_rig_default_config(&rig->config);
    config = &rig->config;
    if (!(config->period_s > 0.0 && config->period_s < 1.0 && config->watchdog_s > 0.0
          && config->torque_min_Nmm < config->torque_max_Nmm && config->slew_Nmm_s > 0.0)
        || (config->controller.step != NULL && config->controller.reset == NULL))
        return B2H_BAD_ARGUMENT;
    if (key_len < KEY_MIN_BYTES || key_len > KEY_MAX_BYTES) return B2H_BAD_KEY;
    if (rig->config.controller.step == NULL) { /* the exported HHC, its state inside the rig */
        rig->config.controller.step = b2h_hhc_step;
        rig->config.controller.reset = b2h_hhc_reset;
        rig->config.controller.state = &rig->hhc;
    }
    rig->period_us = (uint32_t)nearbyint(config->period_s * 1e6); /* round half even, as Python's round() */
    rig->slew_step_Nmm = config->slew_Nmm_s * config->period_s;
    rig->challenges_left = CHALLENGES_PER_TICK;
    rig->reason = B2H_REASON_OK;
    for (i = 0; i < B2H_USED_NONCES; ++i) rig->used[i].until_s = -INFINITY;
    rig->key = b2h_mac_new();
    rig->secret = b2h_mac_new();
    rig->session.key = b2h_mac_new();
    if (secret == NULL) { /* R: fresh for each rig start ("Sequence" 1) */
        if (!b2h_random(drawn, sizeof drawn)) {
            b2h_rig_release(rig);
            return B2H_CRYPTO_ERROR;
        }
        secret = drawn;
    }
    ok = rig->key != NULL && rig->secret != NULL && rig->session.key != NULL && b2h_mac_set_key(rig->key, key, key_len)
         && b2h_mac_set_key(rig->secret, secret, 32);
    memset(drawn, 0, sizeof drawn);
    if (!ok) {
        b2h_rig_release(rig);
        return B2H_CRYPTO_ERROR;
    }
    rig->config.controller.reset(rig->config.controller.state);
    return B2H_OK;
}

void b2h_rig_release(b2h_rig *rig) {
    if (rig == NULL) return;
    b2h_mac_free(rig->key);
    b2h_mac_free(rig->secret);
    b2h_mac_free(rig->session.key);
    rig->key = rig->secret = rig->session.key = NULL;
}

b2h_rig *b2h_rig_new(const uint8_t *key, size_t key_len, const uint8_t secret[32], const b2h_rig_config *config) {
    b2h_rig *rig = malloc(sizeof *rig);
    if (rig != NULL && b2h_rig_init(rig, key, key_len, secret, config) != B2H_OK) {
        free(rig);
        rig = NULL;
    }
    return rig;
}

void b2h_rig_delete(b2h_rig *rig) {
    b2h_rig_release(rig);
    free(rig);
}

size_t b2h_rig_size(void) { return sizeof(b2h_rig); }

size_t b2h_rig_config_size(void) { return sizeof(b2h_rig_config); }

void b2h_rig_get_state(const b2h_rig *rig, b2h_rig_state *state) {
    const b2h_session *s = &rig->session;
    size_t i;
    memset(state, 0, sizeof *state);
    state->armed = s->open;
    state->running = s->open && s->running;
    state->reason = rig->reason;
    state->session = s->id;
    state->sample = s->sample;
    state->window_highest = s->window.highest;
    state->last_reference_Nmm = s->last_reference_Nmm;
    state->last_useful_s = s->last_useful_s;
    state->gap_samples = s->gap_samples;
    state->ending = s->open ? s->ending : -1;
    state->interactive = s->open && s->interactive;
    for (i = 0; i < B2H_REFERENCE_WINDOW; ++i) state->references_held += s->stored[i] != 0;
    state->counters = rig->counters;
}
