/* Reference implementation of firmware_proto/SPEC.md: no malloc, no recursion, buffers of
 * fixed size, every loop bounded by ALICE_MAX_FRAME. */
#include "alice_proto.h"

#include <string.h>

#define OFF(member) ((uint8_t)offsetof(alice_msg_t, u.member))

uint16_t alice_crc16(const uint8_t *data, size_t n)
{
    uint16_t crc = 0xFFFFu;
    size_t i;
    for (i = 0; i < n; ++i) {
        uint8_t bit;
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (bit = 0; bit < 8; ++bit) {
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

static const alice_field_t F_HELLO[] = {{OFF(hello.version), 1, 1}};
static const alice_field_t F_SET_TARGETS[] = {{OFF(set_targets.pulse_us), 2, ALICE_CHANNELS}};
static const alice_field_t F_SET_LIMITS[] = {
    {OFF(set_limits.channel), 1, 1},       {OFF(set_limits.min_pulse_us), 2, 1},
    {OFF(set_limits.max_pulse_us), 2, 1},  {OFF(set_limits.park_pulse_us), 2, 1},
    {OFF(set_limits.max_slew_us), 2, 1}};
static const alice_field_t F_HEARTBEAT[] = {{OFF(heartbeat.host_cycle), 2, 1}};
static const alice_field_t F_PARK[] = {{OFF(park.mode), 1, 1}};
static const alice_field_t F_SET_WATCHDOG[] = {{OFF(set_watchdog.timeout_ms), 2, 1}};
static const alice_field_t F_HELLO_REPLY[] = {
    {OFF(hello_reply.version), 1, 1}, {OFF(hello_reply.channels), 1, 1},
    {OFF(hello_reply.watchdog_ms), 2, 1}, {OFF(hello_reply.fault), 1, 1}};
static const alice_field_t F_STATUS[] = {
    {OFF(status.host_cycle), 2, 1}, {OFF(status.pulse_us), 2, ALICE_CHANNELS},
    {OFF(status.moving), 1, 1},     {OFF(status.fault), 1, 1},
    {OFF(status.watchdog), 1, 1},   {OFF(status.crc_errors), 2, 1},
    {OFF(status.resyncs), 2, 1},    {OFF(status.seq_gaps), 2, 1}};
static const alice_field_t F_ACK[] = {{OFF(ack.type), 1, 1}};
static const alice_field_t F_NACK[] = {
    {OFF(nack.type), 1, 1}, {OFF(nack.error), 1, 1}, {OFF(nack.detail), 1, 1}};
static const alice_field_t F_FAULT[] = {{OFF(fault.fault), 1, 1}, {OFF(fault.detail), 1, 1}};

#define N(a) ((uint8_t)(sizeof(a) / sizeof((a)[0])))
#ifdef ALICE_PROTO_FIELD_NAMES
static const char *const N_HELLO[] = {"version"};
static const char *const N_SET_TARGETS[] = {"pulse_us"};
static const char *const N_SET_LIMITS[] = {"channel", "min_pulse_us", "max_pulse_us",
                                           "park_pulse_us", "max_slew_us"};
static const char *const N_HEARTBEAT[] = {"host_cycle"};
static const char *const N_PARK[] = {"mode"};
static const char *const N_SET_WATCHDOG[] = {"timeout_ms"};
static const char *const N_HELLO_REPLY[] = {"version", "channels", "watchdog_ms", "fault"};
static const char *const N_STATUS[] = {"host_cycle", "pulse_us", "moving", "fault",
                                       "watchdog", "crc_errors", "resyncs", "seq_gaps"};
static const char *const N_ACK[] = {"type"};
static const char *const N_NACK[] = {"type", "error", "detail"};
static const char *const N_FAULT[] = {"fault", "detail"};
#define L(t, len, f, nm) {t, len, N(F_##f), F_##f, #nm, N_##f}
#define L0(t, nm) {t, 0, 0, NULL, #nm, NULL}
#else
#define L(t, len, f, nm) {t, len, N(F_##f), F_##f}
#define L0(t, nm) {t, 0, 0, NULL}
#endif

static const alice_layout_t LAYOUTS[] = {
    L(ALICE_HELLO, 1, HELLO, HELLO),
    L(ALICE_SET_TARGETS, 10, SET_TARGETS, SET_TARGETS),
    L(ALICE_SET_LIMITS, 9, SET_LIMITS, SET_LIMITS),
    L(ALICE_HEARTBEAT, 2, HEARTBEAT, HEARTBEAT),
    L(ALICE_PARK, 1, PARK, PARK),
    L0(ALICE_CLEAR_FAULT, CLEAR_FAULT),
    L(ALICE_SET_WATCHDOG, 2, SET_WATCHDOG, SET_WATCHDOG),
    L(ALICE_HELLO_REPLY, 5, HELLO_REPLY, HELLO_REPLY),
    L(ALICE_STATUS, 21, STATUS, STATUS),
    L(ALICE_ACK, 1, ACK, ACK),
    L(ALICE_NACK, 3, NACK, NACK),
    L(ALICE_FAULT, 2, FAULT, FAULT),
};

const alice_layout_t *alice_layout(uint8_t type)
{
    uint8_t i;
    for (i = 0; i < N(LAYOUTS); ++i) {
        if (LAYOUTS[i].type == type) {
            return &LAYOUTS[i];
        }
    }
    return NULL;
}

uint8_t alice_msg_unpack(const alice_frame_t *frame, alice_msg_t *msg)
{
    const alice_layout_t *layout = alice_layout(frame->type);
    uint8_t *base = (uint8_t *)msg;
    uint8_t f, k, pos = 0;
    if (layout == NULL) {
        return ALICE_UNKNOWN_TYPE;
    }
    if (frame->len != layout->payload_len) {
        return ALICE_BAD_LENGTH;
    }
    memset(msg, 0, sizeof(*msg));
    msg->type = frame->type;
    for (f = 0; f < layout->n_fields; ++f) {
        const alice_field_t *field = &layout->fields[f];
        for (k = 0; k < field->count; ++k) {
            uint8_t *dst = base + field->offset + (size_t)k * field->width;
            if (field->width == 1) {
                *dst = frame->payload[pos++];
            } else {
                uint16_t v = (uint16_t)(frame->payload[pos] | (frame->payload[pos + 1] << 8));
                memcpy(dst, &v, sizeof(v));
                pos = (uint8_t)(pos + 2);
            }
        }
    }
    return ALICE_OK;
}

uint8_t alice_msg_pack(const alice_msg_t *msg, uint8_t payload[ALICE_MAX_PAYLOAD])
{
    const alice_layout_t *layout = alice_layout(msg->type);
    const uint8_t *base = (const uint8_t *)msg;
    uint8_t f, k, pos = 0;
    if (layout == NULL) {
        return 0;
    }
    for (f = 0; f < layout->n_fields; ++f) {
        const alice_field_t *field = &layout->fields[f];
        for (k = 0; k < field->count; ++k) {
            const uint8_t *src = base + field->offset + (size_t)k * field->width;
            if (field->width == 1) {
                payload[pos++] = *src;
            } else {
                uint16_t v;
                memcpy(&v, src, sizeof(v));
                payload[pos++] = (uint8_t)(v & 0xFFu);
                payload[pos++] = (uint8_t)(v >> 8);
            }
        }
    }
    return pos;
}

uint8_t alice_encode(uint8_t seq, const alice_msg_t *msg, uint8_t out[ALICE_MAX_FRAME])
{
    uint8_t len;
    uint16_t crc;
    if (alice_layout(msg->type) == NULL) {
        return 0;
    }
    len = alice_msg_pack(msg, &out[4]);
    out[0] = ALICE_SOF;
    out[1] = len;
    out[2] = seq;
    out[3] = msg->type;
    crc = alice_crc16(&out[1], (size_t)len + 3u);
    out[4 + len] = (uint8_t)(crc & 0xFFu);
    out[5 + len] = (uint8_t)(crc >> 8);
    return (uint8_t)(len + ALICE_OVERHEAD);
}

void alice_decoder_init(alice_decoder_t *dec)
{
    memset(dec, 0, sizeof(*dec));
    dec->aligned = 1;
}

int alice_decoder_push(alice_decoder_t *dec, uint8_t byte)
{
    if (dec->n >= ALICE_MAX_FRAME) {
        return 0;
    }
    dec->buf[dec->n++] = byte;
    return 1;
}

static void discard_first(alice_decoder_t *dec)
{
    memmove(dec->buf, dec->buf + 1, (size_t)dec->n - 1u);
    dec->n--;
    if (dec->aligned) {
        dec->aligned = 0;
        dec->resyncs++;
    }
}

int alice_decoder_next(alice_decoder_t *dec, alice_frame_t *out)
{
    while (dec->n > 0) {
        uint8_t len, end;
        if (dec->buf[0] != ALICE_SOF) {
            discard_first(dec);
            continue;
        }
        if (dec->n < 2) {
            return 0;
        }
        len = dec->buf[1];
        if (len > ALICE_MAX_PAYLOAD) {
            dec->length_errors++;
            discard_first(dec);
            continue;
        }
        end = (uint8_t)(ALICE_OVERHEAD + len);
        if (dec->n < end) {
            return 0;
        }
        if (alice_crc16(&dec->buf[1], (size_t)len + 3u) !=
            (uint16_t)(dec->buf[end - 2] | (dec->buf[end - 1] << 8))) {
            dec->crc_errors++;
            discard_first(dec);
            continue;
        }
        out->len = len;
        out->seq = dec->buf[2];
        out->type = dec->buf[3];
        memcpy(out->payload, &dec->buf[4], len);
        memmove(dec->buf, dec->buf + end, (size_t)(dec->n - end));
        dec->n = (uint8_t)(dec->n - end);
        dec->aligned = 1;
        return 1;
    }
    return 0;
}
