/* The PIC's behaviour (firmware_proto/SPEC.md section 5) on top of alice_proto: limits,
 * targets and the output pulses it drives, the 20 ms refresh, the watchdog, the latched
 * fault and the receive counters. C99, no heap, no recursion, integer microseconds.
 * The firmware calls alice_pic_boot once, alice_pic_receive for received bytes and
 * alice_pic_tick at least every millisecond, and sends what alice_pic_take_tx hands out.
 * The hobby servos themselves are not modelled: the PIC drives pulses and knows a servo's
 * position only once, at boot (the measured position). */
#ifndef ALICE_PIC_H
#define ALICE_PIC_H

#include "alice_proto.h"

#define ALICE_REFRESH_US 20000u
#define ALICE_DEFAULT_WATCHDOG_MS 250u
#define ALICE_MAX_CATCH_UP_REFRESHES 50u
#define ALICE_HW_MIN_PULSE_US 500u
#define ALICE_HW_MAX_PULSE_US 2500u
#define ALICE_TX_CAP 256u

typedef struct {
    uint16_t min_pulse_us, max_pulse_us, park_pulse_us, max_slew_us;
    uint16_t target_us, output_us;
} alice_channel_t;

typedef struct {
    alice_channel_t ch[ALICE_CHANNELS];
    alice_decoder_t dec;
    uint32_t last_valid_rx_us; /* wrapping microsecond clock; differences are exact */
    uint32_t next_refresh_us;
    uint16_t watchdog_ms;
    uint16_t seq_gaps;
    uint8_t fault;    /* enum alice_fault */
    uint8_t watchdog; /* enum alice_watchdog */
    uint8_t have_last_seq, last_seq;
    uint8_t own_seq;  /* SEQ of the next unsolicited FAULT */
    uint8_t tx[ALICE_TX_CAP];
    uint16_t tx_n;
    uint16_t tx_overflows; /* frames that did not fit into tx (not drained in time) */
} alice_pic_t;

/* Power-up or reboot at now_us with each servo's measured position (pulse us). */
void alice_pic_boot(alice_pic_t *pic, uint32_t now_us, const uint16_t measured_us[ALICE_CHANNELS]);
/* Run the clock to now_us: every 20 ms refresh due by then, each after the watchdog check
 * at its instant, then the watchdog check at now_us. */
void alice_pic_tick(alice_pic_t *pic, uint32_t now_us);
/* Bytes received at now_us (any split of the stream). */
void alice_pic_receive(alice_pic_t *pic, uint32_t now_us, const uint8_t *data, size_t n);
/* Frames to send, in order: copies up to cap bytes to out, returns how many, removes them. */
size_t alice_pic_take_tx(alice_pic_t *pic, uint8_t *out, size_t cap);

#endif
