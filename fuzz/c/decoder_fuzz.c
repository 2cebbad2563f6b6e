/* libFuzzer harness for the C reference decoder (firmware_proto/c), built by `make fuzz`:
 *   clang -fsanitize=fuzzer,address,undefined ... fuzz/c/decoder_fuzz.c alice_proto.c
 * The first input byte picks a mode:
 *   odd  - the rest is raw line noise, pushed byte by byte. Every emitted frame must be a
 *          byte-exact, CRC-valid substring of the input, never longer than the limit; the
 *          decoder never holds more than one frame; a message that unpacks packs back to
 *          the same payload and re-encodes to the same bytes.
 *   even - the rest describes frames (type, seq, length, payload) separated by SOF-free
 *          noise; they are built here with a correct CRC, so the fuzzer reaches message
 *          handling. Every one of them must come out, in order, and nothing else.
 * Any violation calls __builtin_trap(), which libFuzzer reports as a crash. */
#include <stdint.h>
#include <string.h>

#include "alice_proto.h"

#define CHECK(cond)              \
    do {                         \
        if (!(cond)) {           \
            __builtin_trap();    \
        }                        \
    } while (0)

enum { MAX_FRAMES = 64, MAX_STREAM = MAX_FRAMES * (ALICE_MAX_FRAME + 16) };

static size_t frame_bytes(const alice_frame_t *f, uint8_t out[ALICE_MAX_FRAME])
{
    uint16_t crc;
    out[0] = ALICE_SOF;
    out[1] = f->len;
    out[2] = f->seq;
    out[3] = f->type;
    memcpy(&out[4], f->payload, f->len);
    crc = alice_crc16(&out[1], (size_t)f->len + 3u);
    out[4 + f->len] = (uint8_t)(crc & 0xFFu);
    out[5 + f->len] = (uint8_t)(crc >> 8);
    return (size_t)f->len + ALICE_OVERHEAD;
}

static int contains(const uint8_t *hay, size_t n, const uint8_t *needle, size_t m)
{
    size_t i;
    for (i = 0; i + m <= n; i++) {
        if (memcmp(hay + i, needle, m) == 0) {
            return 1;
        }
    }
    return 0;
}

static void check_message(const alice_frame_t *f)
{
    alice_msg_t msg;
    uint8_t payload[ALICE_MAX_PAYLOAD];
    uint8_t again[ALICE_MAX_FRAME], built[ALICE_MAX_FRAME];
    uint8_t code = alice_msg_unpack(f, &msg);
    const alice_layout_t *layout = alice_layout(f->type);
    if (layout == NULL) {
        CHECK(code == ALICE_UNKNOWN_TYPE);
        return;
    }
    if (layout->payload_len != f->len) {
        CHECK(code == ALICE_BAD_LENGTH);
        return;
    }
    CHECK(code == ALICE_OK);
    CHECK(alice_msg_pack(&msg, payload) == f->len);
    CHECK(memcmp(payload, f->payload, f->len) == 0);
    CHECK(alice_encode(f->seq, &msg, again) == f->len + ALICE_OVERHEAD);
    CHECK(frame_bytes(f, built) == f->len + ALICE_OVERHEAD);
    CHECK(memcmp(again, built, (size_t)f->len + ALICE_OVERHEAD) == 0);
}

static void check_raw(const uint8_t *data, size_t size)
{
    alice_decoder_t dec;
    alice_frame_t f;
    uint8_t bytes[ALICE_MAX_FRAME];
    size_t i;
    alice_decoder_init(&dec);
    for (i = 0; i < size; i++) {
        CHECK(alice_decoder_push(&dec, data[i]));
        while (alice_decoder_next(&dec, &f)) {
            CHECK(f.len <= ALICE_MAX_PAYLOAD);
            CHECK(contains(data, i + 1, bytes, frame_bytes(&f, bytes)));
            check_message(&f);
        }
        CHECK(dec.n < ALICE_MAX_FRAME);
    }
}

static void check_framed(const uint8_t *data, size_t size)
{
    static uint8_t stream[MAX_STREAM];
    static alice_frame_t sent[MAX_FRAMES];
    size_t at = 0, n = 0, pos = 0, got = 0, i;
    alice_decoder_t dec;
    alice_frame_t f;
    while (pos + 4 <= size && n < MAX_FRAMES) {
        size_t noise = data[pos++] & 15u, k;
        alice_frame_t *s = &sent[n];
        const alice_layout_t *layout;
        for (k = 0; k < noise && pos < size; k++, pos++) {
            stream[at++] = data[pos] == ALICE_SOF ? 0x5Au : data[pos];
        }
        if (pos + 3 > size) {
            break;
        }
        s->type = data[pos++];
        s->seq = data[pos++];
        layout = alice_layout(s->type);
        /* high bit clear: the type's own length (reaches unpack); set: any length */
        s->len = (data[pos] & 0x80u) || layout == NULL ? (uint8_t)(data[pos] % 33u)
                                                        : layout->payload_len;
        pos++;
        memset(s->payload, 0, sizeof(s->payload));
        for (k = 0; k < s->len && pos < size; k++) {
            s->payload[k] = data[pos++];
        }
        at += frame_bytes(s, &stream[at]);
        n++;
    }
    alice_decoder_init(&dec);
    for (i = 0; i < at; i++) {
        CHECK(alice_decoder_push(&dec, stream[i]));
        while (alice_decoder_next(&dec, &f)) {
            CHECK(got < n);
            CHECK(f.seq == sent[got].seq && f.type == sent[got].type);
            CHECK(f.len == sent[got].len && memcmp(f.payload, sent[got].payload, f.len) == 0);
            check_message(&f);
            got++;
        }
    }
    CHECK(got == n);
    CHECK(dec.crc_errors == 0 && dec.length_errors == 0 && dec.n == 0);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (size == 0) {
        return 0;
    }
    if (data[0] & 1u) {
        check_raw(data + 1, size - 1);
    } else {
        check_framed(data + 1, size - 1);
    }
    return 0;
}
