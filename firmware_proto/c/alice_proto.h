/* ALiCE II main board <-> PIC wire protocol, version 1: reference encoder and streaming
 * decoder in portable C99, no dynamic memory, fixed buffers (firmware_proto/SPEC.md). */
#ifndef ALICE_PROTO_H
#define ALICE_PROTO_H

#include <stddef.h>
#include <stdint.h>

#define ALICE_PROTOCOL_VERSION 1u
#define ALICE_SOF 0xA5u
#define ALICE_MAX_PAYLOAD 32u
#define ALICE_OVERHEAD 6u
#define ALICE_MAX_FRAME (ALICE_OVERHEAD + ALICE_MAX_PAYLOAD)
#define ALICE_CHANNELS 5u
#define ALICE_NO_DETAIL 0xFFu

enum alice_type {
    ALICE_HELLO = 0x01, ALICE_SET_TARGETS = 0x02, ALICE_SET_LIMITS = 0x03,
    ALICE_HEARTBEAT = 0x04, ALICE_PARK = 0x05, ALICE_CLEAR_FAULT = 0x06,
    ALICE_SET_WATCHDOG = 0x07, ALICE_HELLO_REPLY = 0x81, ALICE_STATUS = 0x82,
    ALICE_ACK = 0x83, ALICE_NACK = 0x84, ALICE_FAULT = 0x85
};

enum alice_nack {
    ALICE_OK = 0, ALICE_UNKNOWN_TYPE = 1, ALICE_BAD_LENGTH = 2, ALICE_BAD_VERSION = 3,
    ALICE_BAD_CHANNEL = 4, ALICE_OUT_OF_RANGE = 5, ALICE_FAULT_LATCHED = 6, ALICE_BAD_VALUE = 7
};

enum alice_fault { ALICE_FAULT_NONE = 0, ALICE_FAULT_WATCHDOG = 1, ALICE_FAULT_RESET = 2 };
enum alice_watchdog { ALICE_WD_DISARMED = 0, ALICE_WD_ARMED = 1, ALICE_WD_TRIPPED = 2 };

typedef struct {
    uint8_t seq;
    uint8_t type;
    uint8_t len;
    uint8_t payload[ALICE_MAX_PAYLOAD];
} alice_frame_t;

typedef struct {
    uint8_t buf[ALICE_MAX_FRAME];
    uint8_t n;        /* bytes held */
    uint8_t aligned;  /* 1 at start and after every emitted frame */
    uint16_t crc_errors;
    uint16_t length_errors;
    uint16_t resyncs;
} alice_decoder_t;

typedef struct {
    uint8_t type;
    union {
        struct { uint8_t version; } hello;
        struct { uint16_t pulse_us[ALICE_CHANNELS]; } set_targets;
        struct {
            uint8_t channel;
            uint16_t min_pulse_us, max_pulse_us, park_pulse_us, max_slew_us;
        } set_limits;
        struct { uint16_t host_cycle; } heartbeat;
        struct { uint8_t mode; } park;
        struct { uint16_t timeout_ms; } set_watchdog;
        struct { uint8_t version, channels; uint16_t watchdog_ms; uint8_t fault; } hello_reply;
        struct {
            uint16_t host_cycle;
            uint16_t pulse_us[ALICE_CHANNELS];
            uint8_t moving, fault, watchdog;
            uint16_t crc_errors, resyncs, seq_gaps;
        } status;
        struct { uint8_t type; } ack;
        struct { uint8_t type, error, detail; } nack;
        struct { uint8_t fault, detail; } fault;
    } u;
} alice_msg_t;

/* One field of a payload: where it lives in alice_msg_t, its width (1 or 2 bytes) and
 * how many consecutive values it has. The payload is the fields in order, little-endian. */
typedef struct {
    uint8_t offset;
    uint8_t width;
    uint8_t count;
} alice_field_t;

typedef struct {
    uint8_t type;
    uint8_t payload_len;
    uint8_t n_fields;
    const alice_field_t *fields;
#ifdef ALICE_PROTO_FIELD_NAMES
    const char *name;
    const char *const *field_names;
#endif
} alice_layout_t;

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor. */
uint16_t alice_crc16(const uint8_t *data, size_t n);

/* The layout of a message type, or NULL for an unknown type. */
const alice_layout_t *alice_layout(uint8_t type);

/* Payload <-> message. unpack returns ALICE_OK, ALICE_UNKNOWN_TYPE or ALICE_BAD_LENGTH. */
uint8_t alice_msg_unpack(const alice_frame_t *frame, alice_msg_t *msg);
uint8_t alice_msg_pack(const alice_msg_t *msg, uint8_t payload[ALICE_MAX_PAYLOAD]);

/* The whole frame of msg with sequence number seq; returns its length (0: unknown type). */
uint8_t alice_encode(uint8_t seq, const alice_msg_t *msg, uint8_t out[ALICE_MAX_FRAME]);

/* Streaming decoder (SPEC.md section 2). After every alice_decoder_push, call
 * alice_decoder_next until it returns 0; it returns 1 each time it fills *out. */
void alice_decoder_init(alice_decoder_t *dec);
int alice_decoder_push(alice_decoder_t *dec, uint8_t byte); /* 0: full, call next first */
int alice_decoder_next(alice_decoder_t *dec, alice_frame_t *out);

#endif
