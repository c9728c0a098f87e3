/*
 * frame_tool.c - command-line driver of the C serial framer, for the
 * C-vs-Python cross-check in tests/test_framing_py.py.
 *
 *   frame_tool parse [CHUNK]
 *       Reads a raw byte stream on stdin and runs one pb_frame_parser_t over
 *       it, CHUNK bytes at a time through pb_frame_parser_feed_buf (default
 *       4096). Prints one line per good frame:
 *           frame MSGID SEQ DATA        (two-digit hex; DATA "-" if empty)
 *       and at the end one line:
 *           counters frames_ok=N oversized=N cobs_error=N too_short=N bad_crc=N pending=N discarding=0|1
 *
 *   frame_tool encode
 *       Reads lines "MSGID SEQ DATA" (hex; DATA "-" if empty) on stdin and
 *       prints, per line, the frame pb_frame_encode() makes, as hex, or
 *       "error" if it refuses the input.
 *
 * Exit status 0 on success, 2 on a usage or I/O error.
 */
#include <inttypes.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "pb_serial_frame.h"

static void print_hex(const uint8_t *p, size_t n)
{
    if (n == 0u) {
        (void)fputs("-", stdout);
    }
    for (size_t i = 0u; i < n; i++) {
        (void)printf("%02x", (unsigned)p[i]);
    }
}

static int do_parse(size_t chunk)
{
    static uint8_t buf[65536];
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    if (chunk == 0u || chunk > sizeof(buf)) {
        return 2;
    }
    for (;;) {
        const size_t n = fread(buf, 1u, chunk, stdin);
        size_t pos = 0u;
        while (pos < n) {
            pb_frame_t f;
            bool got = false;
            const size_t used = pb_frame_parser_feed_buf(&S, &buf[pos], n - pos, &f, &got);
            if (used == 0u) {
                return 2; /* cannot happen with valid arguments */
            }
            pos += used;
            if (got) {
                (void)printf("frame %02x %02x ", (unsigned)f.msg_id, (unsigned)f.seq);
                print_hex(f.data, f.len);
                (void)putchar('\n');
            }
        }
        if (n < chunk) {
            break;
        }
    }
    if (ferror(stdin)) {
        return 2;
    }
    (void)printf("counters frames_ok=%" PRIu32 " oversized=%" PRIu32 " cobs_error=%" PRIu32
                 " too_short=%" PRIu32 " bad_crc=%" PRIu32 " pending=%u discarding=%d\n",
                 S.counters.frames_ok, S.counters.oversized, S.counters.cobs_error,
                 S.counters.too_short, S.counters.bad_crc, (unsigned)S.len,
                 S.discarding ? 1 : 0);
    return 0;
}

static int hex_nibble(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    return -1;
}

static int do_encode(void)
{
    char line[256];
    while (fgets(line, (int)sizeof(line), stdin) != NULL) {
        unsigned id = 0u;
        unsigned seq = 0u;
        char hex[128];
        if (sscanf(line, "%x %x %127s", &id, &seq, hex) != 3 || id > 0xFFu || seq > 0xFFu) {
            return 2;
        }
        uint8_t data[64];
        size_t len = 0u;
        if (strcmp(hex, "-") != 0) {
            const size_t hl = strlen(hex);
            if ((hl % 2u) != 0u || hl / 2u > sizeof(data)) {
                return 2;
            }
            for (size_t i = 0u; i < hl; i += 2u) {
                const int hi = hex_nibble(hex[i]);
                const int lo = hex_nibble(hex[i + 1u]);
                if (hi < 0 || lo < 0) {
                    return 2;
                }
                data[len++] = (uint8_t)((hi << 4) | lo);
            }
        }
        uint8_t out[PB_FRAME_MAX_WIRE];
        const size_t n = pb_frame_encode((uint8_t)id, (uint8_t)seq, data, len, out, sizeof(out));
        if (n == 0u) {
            (void)fputs("error", stdout);
        } else {
            print_hex(out, n);
        }
        (void)putchar('\n');
    }
    return ferror(stdin) ? 2 : 0;
}

int main(int argc, char **argv)
{
    if (argc >= 2 && strcmp(argv[1], "parse") == 0) {
        size_t chunk = 4096u;
        if (argc >= 3) {
            chunk = (size_t)strtoul(argv[2], NULL, 10);
        }
        return do_parse(chunk);
    }
    if (argc == 2 && strcmp(argv[1], "encode") == 0) {
        return do_encode();
    }
    (void)fputs("usage: frame_tool parse [CHUNK] | frame_tool encode\n", stderr);
    return 2;
}
