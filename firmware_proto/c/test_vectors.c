/* Host test: run the reference decoder and encoder over every golden vector file given on
 * the command line. Exit status 0 only if every vector passes and at least one ran. */
#include <stdio.h>
#include <string.h>

#include "alice_pic.h"
#include "alice_proto.h"
#include "json_min.h"

#define MAX_TEXT (1 << 18)
#define MAX_NODES 16384
#define MAX_BYTES 512
#define MAX_FRAMES 32

static char text[MAX_TEXT];
static json_node pool[MAX_NODES];
static int failures;
static int scenarios_run;

static void fail(const char *vector, const char *what)
{
    printf("FAIL %s: %s\n", vector, what);
    failures++;
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

static int from_hex(const json_node *s, uint8_t *out, int cap)
{
    size_t i;
    if (s->kind != JSON_STRING || s->len % 2 != 0 || (int)(s->len / 2) > cap) return -1;
    for (i = 0; i < s->len; i += 2) {
        int hi = hexval(s->str[i]), lo = hexval(s->str[i + 1]);
        if (hi < 0 || lo < 0) return -1;
        out[i / 2] = (uint8_t)(hi << 4 | lo);
    }
    return (int)(s->len / 2);
}

static long num(int node, const char *key)
{
    int n = json_get(pool, node, key);
    return (n >= 0 && pool[n].kind == JSON_NUMBER) ? pool[n].number : -1;
}

static int str_is(int node, const char *want)
{
    return node >= 0 && pool[node].kind == JSON_STRING && pool[node].len == strlen(want) &&
           strncmp(pool[node].str, want, pool[node].len) == 0;
}

/* Read (set = 0) or write (set = 1) the value(s) of one JSON field through the layout. */
static int field_io(alice_msg_t *msg, const alice_field_t *f, int value_node, int set)
{
    uint8_t *base = (uint8_t *)msg;
    int k, node = value_node;
    if (f->count > 1) {
        if (pool[value_node].kind != JSON_ARRAY) return 0;
        node = pool[value_node].first_child;
    }
    for (k = 0; k < f->count; ++k) {
        uint8_t *at = base + f->offset + (size_t)k * f->width;
        long have;
        uint16_t v16;
        if (node < 0 || pool[node].kind != JSON_NUMBER) return 0;
        if (set) {
            v16 = (uint16_t)pool[node].number;
            if (f->width == 1) *at = (uint8_t)v16; else memcpy(at, &v16, 2);
        } else {
            if (f->width == 1) have = *at; else { memcpy(&v16, at, 2); have = v16; }
            if (have != pool[node].number) return 0;
        }
        node = pool[node].next;
    }
    return f->count == 1 || node < 0;
}

static int fields_io(alice_msg_t *msg, const alice_layout_t *layout, int fields, int set)
{
    uint8_t i;
    int n_json = 0, c;
    for (c = pool[fields].first_child; c >= 0; c = pool[c].next) n_json++;
    if (n_json != layout->n_fields) return 0;
    for (i = 0; i < layout->n_fields; ++i) {
        int value = json_get(pool, fields, layout->field_names[i]);
        if (value < 0 || !field_io(msg, &layout->fields[i], value, set)) return 0;
    }
    return 1;
}

static const char *nack_name(uint8_t code)
{
    return code == ALICE_UNKNOWN_TYPE ? "UNKNOWN_TYPE" : code == ALICE_BAD_LENGTH ? "BAD_LENGTH"
                                                                                 : "?";
}

static void check_frame(const char *name, const alice_frame_t *got, int want)
{
    alice_msg_t msg;
    uint8_t rc = alice_msg_unpack(got, &msg);
    int err = json_get(pool, want, "message_error");
    if (got->seq != num(want, "seq") || got->type != num(want, "type_code")) {
        fail(name, "frame SEQ or TYPE differs");
        return;
    }
    if (err >= 0) {
        if (!str_is(err, nack_name(rc))) fail(name, "message check result differs");
        return;
    }
    if (rc != ALICE_OK) {
        fail(name, "message check refused a valid frame");
        return;
    }
    if (!str_is(json_get(pool, want, "type"), alice_layout(got->type)->name)) {
        fail(name, "type name differs");
    } else if (!fields_io(&msg, alice_layout(got->type), json_get(pool, want, "fields"), 0)) {
        fail(name, "decoded fields differ");
    }
}

static void check_encode(const char *name, int want, const uint8_t *bytes, int n)
{
    alice_msg_t msg;
    uint8_t out[ALICE_MAX_FRAME];
    const alice_layout_t *layout = alice_layout((uint8_t)num(want, "type_code"));
    memset(&msg, 0, sizeof(msg));
    msg.type = (uint8_t)num(want, "type_code");
    if (layout == NULL || !fields_io(&msg, layout, json_get(pool, want, "fields"), 1)) {
        fail(name, "cannot build the message to encode");
        return;
    }
    if (alice_encode((uint8_t)num(want, "seq"), &msg, out) != n || memcmp(out, bytes, (size_t)n)) {
        fail(name, "encoded bytes differ");
    }
}

static void run_vector(int v)
{
    static uint8_t bytes[MAX_BYTES];
    alice_frame_t frames[MAX_FRAMES];
    alice_decoder_t dec;
    const char *name = "?";
    int name_node = json_get(pool, v, "name");
    int want = pool[json_get(pool, v, "frames")].first_child;
    int ctr = json_get(pool, v, "counters");
    int n = from_hex(&pool[json_get(pool, v, "hex")], bytes, MAX_BYTES);
    int i, got = 0;
    static char name_buf[128];
    if (name_node >= 0 && pool[name_node].len < sizeof(name_buf)) {
        memcpy(name_buf, pool[name_node].str, pool[name_node].len);
        name_buf[pool[name_node].len] = '\0';
        name = name_buf;
    }
    if (n < 0) {
        fail(name, "bad hex");
        return;
    }
    alice_decoder_init(&dec);
    for (i = 0; i < n; ++i) {
        alice_decoder_push(&dec, bytes[i]);
        while (got < MAX_FRAMES && alice_decoder_next(&dec, &frames[got])) got++;
    }
    for (i = 0; i < got && want >= 0; ++i, want = pool[want].next) check_frame(name, &frames[i], want);
    if (i != got || want >= 0) fail(name, "number of frames differs");
    if (dec.crc_errors != num(ctr, "crc_errors") || dec.length_errors != num(ctr, "length_errors") ||
        dec.resyncs != num(ctr, "resyncs")) {
        fail(name, "decoder counters differ");
    }
    if (dec.n != num(v, "pending_bytes")) fail(name, "pending bytes differ");
    if (pool[json_get(pool, v, "encode")].number) {
        check_encode(name, pool[json_get(pool, v, "frames")].first_child, bytes, n);
    }
}

static void copy_name(int node, char *buf, size_t cap)
{
    size_t n = (node >= 0 && pool[node].kind == JSON_STRING) ? pool[node].len : 0;
    if (n >= cap) n = cap - 1;
    if (n > 0) memcpy(buf, pool[node].str, n);
    buf[n] = '\0';
}

/* One PIC behaviour scenario (SPEC.md section 5, vectors/pic_scenarios.json): a boot step,
 * or a tick at t_us followed by the rx bytes fed one at a time; every byte the PIC sends
 * in the step must equal tx. */
static void run_scenario(int s)
{
    static alice_pic_t pic;
    static uint8_t rx[MAX_BYTES], want[MAX_BYTES], got[MAX_BYTES];
    static char name[128], what[256];
    int step, booted = 0;
    copy_name(json_get(pool, s, "name"), name, sizeof(name));
    for (step = pool[json_get(pool, s, "steps")].first_child; step >= 0; step = pool[step].next) {
        uint32_t t_us = (uint32_t)num(step, "t_us");
        int boot = json_get(pool, step, "boot_measured_us");
        int n_rx = from_hex(&pool[json_get(pool, step, "rx")], rx, MAX_BYTES);
        int n_want = from_hex(&pool[json_get(pool, step, "tx")], want, MAX_BYTES);
        size_t n_got;
        int i;
        if (n_rx < 0 || n_want < 0) {
            fail(name, "bad hex in a step");
            return;
        }
        if (boot >= 0) {
            uint16_t measured[ALICE_CHANNELS];
            int k = pool[boot].first_child;
            for (i = 0; i < (int)ALICE_CHANNELS && k >= 0; ++i, k = pool[k].next) {
                measured[i] = (uint16_t)pool[k].number;
            }
            if (i != (int)ALICE_CHANNELS || k >= 0) {
                fail(name, "boot_measured_us needs 5 values");
                return;
            }
            alice_pic_boot(&pic, t_us, measured);
            booted = 1;
        } else if (!booted) {
            fail(name, "a scenario starts with a boot");
            return;
        } else {
            alice_pic_tick(&pic, t_us);
            alice_pic_receive(&pic, t_us, rx, (size_t)n_rx);
        }
        n_got = alice_pic_take_tx(&pic, got, MAX_BYTES);
        if (n_got != (size_t)n_want || memcmp(got, want, n_got) != 0 || pic.tx_overflows) {
            snprintf(what, sizeof(what), "step at t_us=%lu: sent bytes differ", (unsigned long)t_us);
            fail(name, what);
            return;
        }
    }
    scenarios_run++;
}

static int run_file(const char *path)
{
    const char *err = NULL;
    FILE *f = fopen(path, "rb");
    size_t len;
    int root, v, count = 0;
    if (f == NULL) {
        printf("FAIL %s: cannot open\n", path);
        failures++;
        return 0;
    }
    len = fread(text, 1, MAX_TEXT - 1, f);
    fclose(f);
    text[len] = '\0';
    root = json_parse(text, pool, MAX_NODES, &err);
    if (root < 0) {
        printf("FAIL %s: not JSON (%s)\n", path, err);
        failures++;
        return 0;
    }
    if (json_get(pool, root, "scenarios") >= 0) {
        int before = scenarios_run;
        for (v = pool[json_get(pool, root, "scenarios")].first_child; v >= 0; v = pool[v].next) {
            run_scenario(v);
            count++;
        }
        printf("%s: %d scenarios (%d passed)\n", path, count, scenarios_run - before);
        return 0;
    }
    for (v = pool[json_get(pool, root, "vectors")].first_child; v >= 0; v = pool[v].next) {
        run_vector(v);
        count++;
    }
    printf("%s: %d vectors\n", path, count);
    return count;
}

static uint32_t lcg_state = 12345u;

static uint8_t lcg(void)
{
    lcg_state = lcg_state * 1103515245u + 12345u;
    return (uint8_t)(lcg_state >> 16);
}

/* Random frames (any TYPE, LEN 0..32), SOF-free noise between them, every fifth frame
 * with one bit flipped; fed byte by byte, exactly the intact frames must come out. */
static void stream_self_test(int rounds)
{
    static uint8_t sent[ALICE_MAX_FRAME];
    alice_decoder_t dec;
    alice_frame_t got;
    int r, want = 0, seen = 0, mismatched = 0;
    uint8_t expect_seq = 0, expect_len = 0;
    alice_decoder_init(&dec);
    for (r = 0; r < rounds; ++r) {
        uint8_t len = (uint8_t)(lcg() % (ALICE_MAX_PAYLOAD + 1u)), k, noise = lcg() % 8u;
        uint16_t crc;
        int corrupt = (r % 5 == 4);
        for (k = 0; k < noise; ++k) {
            uint8_t b = lcg();
            alice_decoder_push(&dec, b == ALICE_SOF ? 0 : b);
            while (alice_decoder_next(&dec, &got)) mismatched++; /* noise alone: no frame */
        }
        sent[0] = ALICE_SOF;
        sent[1] = len;
        sent[2] = (uint8_t)r;
        sent[3] = lcg();
        for (k = 0; k < len; ++k) sent[4 + k] = lcg();
        crc = alice_crc16(&sent[1], (size_t)len + 3u);
        sent[4 + len] = (uint8_t)(crc & 0xFFu);
        sent[5 + len] = (uint8_t)(crc >> 8);
        if (corrupt) sent[1 + lcg() % (len + 5u)] ^= (uint8_t)(1u << (lcg() % 8u));
        else want++;
        expect_seq = (uint8_t)r;
        expect_len = len;
        for (k = 0; k < len + ALICE_OVERHEAD; ++k) {
            alice_decoder_push(&dec, sent[k]);
            while (alice_decoder_next(&dec, &got)) {
                seen++;
                if (corrupt || got.seq != expect_seq || got.len != expect_len ||
                    memcmp(got.payload, &sent[4], got.len) != 0) {
                    mismatched++;
                }
            }
        }
        /* a corrupted LEN can leave a candidate waiting: flush it with SOF-free filler */
        for (k = 0; corrupt && k < ALICE_MAX_FRAME; ++k) {
            alice_decoder_push(&dec, 0);
            while (alice_decoder_next(&dec, &got)) mismatched++;
        }
    }
    printf("stream self-test: %d frames sent intact, %d decoded, %d wrong\n", want, seen,
           mismatched);
    if (seen != want || mismatched != 0) fail("stream self-test", "frames lost or invented");
}

int main(int argc, char **argv)
{
    int i, total = 0;
    if (alice_crc16((const uint8_t *)"123456789", 9) != 0x29B1u) fail("crc", "check value");
    stream_self_test(20000);
    for (i = 1; i < argc; ++i) total += run_file(argv[i]);
    printf("%d vectors, %d scenarios, %d failures\n", total, scenarios_run, failures);
    return (total > 0 && scenarios_run > 0 && failures == 0) ? 0 : 1;
}
