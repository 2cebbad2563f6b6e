/* Reference PIC behaviour of firmware_proto/SPEC.md section 5 (see alice_pic.h). The same
 * algorithm as alice/sim/virtual_pic_model.py; both pass vectors/pic_scenarios.json. */
#include "alice_pic.h"

#include <string.h>

static uint16_t clamp16(uint16_t v, uint16_t lo, uint16_t hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

static void emit(alice_pic_t *pic, uint8_t seq, const alice_msg_t *msg)
{
    uint8_t frame[ALICE_MAX_FRAME];
    uint8_t n = alice_encode(seq, msg, frame);
    if ((size_t)pic->tx_n + n > ALICE_TX_CAP) {
        pic->tx_overflows++;
        return;
    }
    memcpy(&pic->tx[pic->tx_n], frame, n);
    pic->tx_n = (uint16_t)(pic->tx_n + n);
}

static void emit_fault(alice_pic_t *pic, uint8_t fault)
{
    alice_msg_t m;
    memset(&m, 0, sizeof(m));
    m.type = ALICE_FAULT;
    m.u.fault.fault = fault;
    m.u.fault.detail = ALICE_NO_DETAIL;
    emit(pic, pic->own_seq, &m);
    pic->own_seq++; /* wraps mod 256 */
}

static void nack(alice_pic_t *pic, uint8_t seq, uint8_t type, uint8_t error, uint8_t detail)
{
    alice_msg_t m;
    memset(&m, 0, sizeof(m));
    m.type = ALICE_NACK;
    m.u.nack.type = type;
    m.u.nack.error = error;
    m.u.nack.detail = detail;
    emit(pic, seq, &m);
}

static void ack(alice_pic_t *pic, uint8_t seq, uint8_t type)
{
    alice_msg_t m;
    memset(&m, 0, sizeof(m));
    m.type = ALICE_ACK;
    m.u.ack.type = type;
    emit(pic, seq, &m);
}

void alice_pic_boot(alice_pic_t *pic, uint32_t now_us, const uint16_t measured_us[ALICE_CHANNELS])
{
    uint8_t i;
    memset(pic, 0, sizeof(*pic)); /* counters, SEQ memory and FAULT SEQ restart at 0 */
    for (i = 0; i < ALICE_CHANNELS; ++i) {
        alice_channel_t *c = &pic->ch[i];
        c->min_pulse_us = 1000u;
        c->max_pulse_us = 2000u;
        c->park_pulse_us = 1500u;
        c->max_slew_us = 10u;
        /* the boot hold: hardware range only, never the default limits (no move) */
        c->output_us = clamp16(measured_us[i], ALICE_HW_MIN_PULSE_US, ALICE_HW_MAX_PULSE_US);
        c->target_us = c->output_us;
    }
    alice_decoder_init(&pic->dec);
    pic->watchdog_ms = ALICE_DEFAULT_WATCHDOG_MS;
    pic->watchdog = ALICE_WD_DISARMED;
    pic->fault = ALICE_FAULT_RESET;
    pic->last_valid_rx_us = now_us;
    pic->next_refresh_us = now_us + ALICE_REFRESH_US;
    emit_fault(pic, ALICE_FAULT_RESET);
}

static uint16_t step_toward(uint16_t current, uint16_t target, uint16_t max_step)
{
    if (target > current) {
        return (uint16_t)(target - current > max_step ? current + max_step : target);
    }
    return (uint16_t)(current - target > max_step ? current - max_step : target);
}

static void check_watchdog(alice_pic_t *pic, uint32_t now_us)
{
    uint8_t i;
    if (pic->watchdog != ALICE_WD_ARMED ||
        (uint32_t)(now_us - pic->last_valid_rx_us) <= (uint32_t)pic->watchdog_ms * 1000u) {
        return;
    }
    for (i = 0; i < ALICE_CHANNELS; ++i) pic->ch[i].target_us = pic->ch[i].park_pulse_us;
    pic->fault = ALICE_FAULT_WATCHDOG;
    pic->watchdog = ALICE_WD_TRIPPED;
    emit_fault(pic, ALICE_FAULT_WATCHDOG);
}

void alice_pic_tick(alice_pic_t *pic, uint32_t now_us)
{
    uint8_t i, done = 0;
    /* in time order: each refresh due at or before now_us ("next <= now" on a wrapping
     * clock) after the watchdog check at its instant, then the check at now_us */
    while ((uint32_t)(now_us - pic->next_refresh_us) < 0x80000000u) {
        if (done == ALICE_MAX_CATCH_UP_REFRESHES) {
            pic->next_refresh_us = now_us + ALICE_REFRESH_US;
            break;
        }
        check_watchdog(pic, pic->next_refresh_us);
        for (i = 0; i < ALICE_CHANNELS; ++i) {
            alice_channel_t *c = &pic->ch[i];
            c->output_us = step_toward(c->output_us, c->target_us, c->max_slew_us);
        }
        pic->next_refresh_us += ALICE_REFRESH_US;
        done++;
    }
    check_watchdog(pic, now_us);
}

static void status(alice_pic_t *pic, uint8_t seq, uint16_t host_cycle)
{
    alice_msg_t m;
    uint8_t i;
    memset(&m, 0, sizeof(m));
    m.type = ALICE_STATUS;
    m.u.status.host_cycle = host_cycle;
    for (i = 0; i < ALICE_CHANNELS; ++i) {
        m.u.status.pulse_us[i] = pic->ch[i].output_us;
        if (pic->ch[i].output_us != pic->ch[i].target_us) {
            m.u.status.moving = (uint8_t)(m.u.status.moving | (1u << i));
        }
    }
    m.u.status.fault = pic->fault;
    m.u.status.watchdog = pic->watchdog;
    m.u.status.crc_errors = pic->dec.crc_errors;
    m.u.status.resyncs = pic->dec.resyncs;
    m.u.status.seq_gaps = pic->seq_gaps;
    emit(pic, seq, &m);
}

static void set_targets(alice_pic_t *pic, uint8_t seq, const alice_msg_t *m)
{
    uint8_t i;
    if (pic->fault != ALICE_FAULT_NONE) { /* before the values: nothing is looked at */
        nack(pic, seq, ALICE_SET_TARGETS, ALICE_FAULT_LATCHED, ALICE_NO_DETAIL);
        return;
    }
    for (i = 0; i < ALICE_CHANNELS; ++i) { /* the first bad channel is reported */
        uint16_t p = m->u.set_targets.pulse_us[i];
        if (p < pic->ch[i].min_pulse_us || p > pic->ch[i].max_pulse_us) {
            nack(pic, seq, ALICE_SET_TARGETS, ALICE_OUT_OF_RANGE, i);
            return;
        }
    }
    for (i = 0; i < ALICE_CHANNELS; ++i) pic->ch[i].target_us = m->u.set_targets.pulse_us[i];
}

static void set_limits(alice_pic_t *pic, uint8_t seq, const alice_msg_t *m)
{
    uint8_t n = m->u.set_limits.channel;
    uint16_t lo = m->u.set_limits.min_pulse_us, hi = m->u.set_limits.max_pulse_us;
    uint16_t park = m->u.set_limits.park_pulse_us, slew = m->u.set_limits.max_slew_us;
    alice_channel_t *c;
    if (n >= ALICE_CHANNELS) { /* before the values; detail = the channel byte received */
        nack(pic, seq, ALICE_SET_LIMITS, ALICE_BAD_CHANNEL, n);
        return;
    }
    if (!(ALICE_HW_MIN_PULSE_US <= lo && lo < hi && hi <= ALICE_HW_MAX_PULSE_US && lo <= park &&
          park <= hi && slew >= 1u && slew <= 2000u)) {
        nack(pic, seq, ALICE_SET_LIMITS, ALICE_BAD_VALUE, n);
        return;
    }
    c = &pic->ch[n];
    c->min_pulse_us = lo;
    c->max_pulse_us = hi;
    c->park_pulse_us = park;
    c->max_slew_us = slew;
    c->target_us = clamp16(c->target_us, lo, hi); /* at once: the next STATUS shows it */
    c->output_us = clamp16(c->output_us, lo, hi);
    ack(pic, seq, ALICE_SET_LIMITS);
}

static void handle(alice_pic_t *pic, uint8_t seq, const alice_msg_t *m)
{
    uint8_t i;
    alice_msg_t r;
    memset(&r, 0, sizeof(r));
    switch (m->type) {
    case ALICE_SET_TARGETS:
        set_targets(pic, seq, m);
        break;
    case ALICE_HEARTBEAT:
        status(pic, seq, m->u.heartbeat.host_cycle);
        break;
    case ALICE_HELLO:
        if (m->u.hello.version != ALICE_PROTOCOL_VERSION) {
            nack(pic, seq, ALICE_HELLO, ALICE_BAD_VERSION, ALICE_NO_DETAIL);
            break;
        }
        r.type = ALICE_HELLO_REPLY;
        r.u.hello_reply.version = ALICE_PROTOCOL_VERSION;
        r.u.hello_reply.channels = ALICE_CHANNELS;
        r.u.hello_reply.watchdog_ms = pic->watchdog_ms;
        r.u.hello_reply.fault = pic->fault;
        emit(pic, seq, &r);
        break;
    case ALICE_SET_LIMITS:
        set_limits(pic, seq, m);
        break;
    case ALICE_PARK:
        if (m->u.park.mode > 1u) {
            nack(pic, seq, ALICE_PARK, ALICE_BAD_VALUE, ALICE_NO_DETAIL);
            break;
        }
        for (i = 0; i < ALICE_CHANNELS; ++i) {
            alice_channel_t *c = &pic->ch[i];
            /* centre: an odd sum rounds down (integer division) */
            c->target_us = m->u.park.mode == 0u
                               ? c->park_pulse_us
                               : (uint16_t)(((uint32_t)c->min_pulse_us + c->max_pulse_us) / 2u);
        }
        ack(pic, seq, ALICE_PARK);
        break;
    case ALICE_CLEAR_FAULT:
        pic->fault = ALICE_FAULT_NONE;
        pic->watchdog = ALICE_WD_ARMED;
        for (i = 0; i < ALICE_CHANNELS; ++i) pic->ch[i].target_us = pic->ch[i].output_us;
        ack(pic, seq, ALICE_CLEAR_FAULT);
        break;
    case ALICE_SET_WATCHDOG:
        if (m->u.set_watchdog.timeout_ms < 20u || m->u.set_watchdog.timeout_ms > 10000u) {
            nack(pic, seq, ALICE_SET_WATCHDOG, ALICE_BAD_VALUE, ALICE_NO_DETAIL);
            break;
        }
        pic->watchdog_ms = m->u.set_watchdog.timeout_ms;
        ack(pic, seq, ALICE_SET_WATCHDOG);
        break;
    default:
        nack(pic, seq, m->type, ALICE_UNKNOWN_TYPE, ALICE_NO_DETAIL);
        break;
    }
}

static void on_frame(alice_pic_t *pic, uint32_t now_us, const alice_frame_t *f)
{
    alice_msg_t m;
    uint8_t rc;
    pic->last_valid_rx_us = now_us;
    if (pic->watchdog == ALICE_WD_DISARMED) pic->watchdog = ALICE_WD_ARMED;
    if (pic->have_last_seq) {
        uint8_t lost = (uint8_t)(f->seq - pic->last_seq - 1u);
        if (lost != 0xFFu) pic->seq_gaps = (uint16_t)(pic->seq_gaps + lost); /* 0xFF: repeat */
    }
    pic->have_last_seq = 1;
    pic->last_seq = f->seq;
    if (f->type == 0u || f->type > ALICE_SET_WATCHDOG) { /* not a host -> PIC type */
        nack(pic, f->seq, f->type, ALICE_UNKNOWN_TYPE, ALICE_NO_DETAIL);
        return;
    }
    rc = alice_msg_unpack(f, &m);
    if (rc != ALICE_OK) {
        nack(pic, f->seq, f->type, rc, ALICE_NO_DETAIL);
        return;
    }
    handle(pic, f->seq, &m);
}

void alice_pic_receive(alice_pic_t *pic, uint32_t now_us, const uint8_t *data, size_t n)
{
    size_t i;
    alice_frame_t f;
    for (i = 0; i < n; ++i) {
        alice_decoder_push(&pic->dec, data[i]); /* never full: drained after every byte */
        while (alice_decoder_next(&pic->dec, &f)) on_frame(pic, now_us, &f);
    }
}

size_t alice_pic_take_tx(alice_pic_t *pic, uint8_t *out, size_t cap)
{
    size_t n = pic->tx_n < cap ? pic->tx_n : cap;
    memcpy(out, pic->tx, n);
    memmove(pic->tx, pic->tx + n, pic->tx_n - n);
    pic->tx_n = (uint16_t)(pic->tx_n - n);
    return n;
}
