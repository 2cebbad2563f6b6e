/* Differential driver for the C reference decoder (firmware_proto/c): reads byte streams
 * from stdin and prints what the decoder makes of each, so tests/fuzz can compare it with
 * the Python decoder and an independent reading of SPEC section 2.
 *
 * Input: records of a 4-byte little-endian length followed by that many stream bytes.
 * Output per record: one line "F <seq> <type> <payload hex>" per emitted frame, then
 * "C <crc_errors> <length_errors> <resyncs> <pending>". Bytes are pushed one at a time,
 * draining the decoder after each push, as the PIC's UART interrupt would. */
#include <stdio.h>
#include <stdlib.h>

#include "alice_proto.h"

static int read_exact(unsigned char *buf, size_t n)
{
    return fread(buf, 1, n, stdin) == n;
}

static void drain(alice_decoder_t *dec)
{
    alice_frame_t frame;
    unsigned i;
    while (alice_decoder_next(dec, &frame)) {
        printf("F %u %u ", frame.seq, frame.type);
        for (i = 0; i < frame.len; i++) {
            printf("%02x", frame.payload[i]);
        }
        printf("\n");
    }
}

int main(void)
{
    static unsigned char stream[1u << 20];
    unsigned char head[4];
    while (read_exact(head, 4)) {
        size_t n = (size_t)head[0] | (size_t)head[1] << 8 | (size_t)head[2] << 16 |
                   (size_t)head[3] << 24;
        size_t i;
        alice_decoder_t dec;
        if (n > sizeof(stream) || !read_exact(stream, n)) {
            fprintf(stderr, "bad record of %lu bytes\n", (unsigned long)n);
            return 2;
        }
        alice_decoder_init(&dec);
        for (i = 0; i < n; i++) {
            if (!alice_decoder_push(&dec, stream[i])) {
                fprintf(stderr, "decoder refused a byte after draining\n");
                return 3;
            }
            drain(&dec);
        }
        printf("C %u %u %u %u\n", dec.crc_errors, dec.length_errors, dec.resyncs, dec.n);
        fflush(stdout);
    }
    return 0;
}
