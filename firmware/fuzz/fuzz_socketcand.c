/*
 * fuzz_socketcand.c - the socketcand client's parser
 * (ports/posix/pb_socketcand_proto.c) fed any text from the server.
 *
 * Input: byte 0 seeds the read sizes (1..64 bytes, xorshift8 steps); the
 * rest is what the server sends. Each read is cut after its first '>', as
 * the link driver (pb_link_socketcand.c, take()) cuts it, and handed to
 * pb_socketcand_scan; a complete element goes to pb_socketcand_element, as
 * handle_element() does. Properties (pb_socketcand_proto.h):
 *   - elem_len never exceeds PB_SOCKETCAND_ELEMENT_MAX; bad_pending grows by
 *     at most one per byte fed;
 *   - a FRAME has an id within its range (11 bits, or 29 when extended),
 *     len <= 8, and written back with pb_socketcand_format_send into a
 *     buffer of exactly PB_SOCKETCAND_SEND_MAX bytes (ASan: no byte past
 *     it) as `< send ID DLC B0 .. >` of at most 43 bytes;
 *   - pb_socketcand_is_word and pb_socketcand_channel_ok take any element.
 */
#include <string.h>

#include "pb_fuzz.h"
#include "pb_socketcand_proto.h"

static uint8_t xorshift8(uint8_t x)
{
    x = (uint8_t)(x ^ (uint8_t)(x << 3));
    x = (uint8_t)(x ^ (uint8_t)(x >> 5));
    return (uint8_t)(x ^ (uint8_t)(x << 4));
}

static void check_element(const pb_socketcand_scanner_t *S)
{
    pb_socketcand_frame_t f;
    /* Exactly the element's bytes on the heap: a read past them is an ASan report. */
    char *elem = malloc(S->elem_len + 1u);
    PB_FUZZ_CHECK(elem != NULL);
    memcpy(elem, S->elem, S->elem_len);
    elem[S->elem_len] = '\0';
    const pb_socketcand_kind_t kind = pb_socketcand_element(elem, S->elem_len, &f);
    PB_FUZZ_CHECK(kind == PB_SOCKETCAND_CHATTER || kind == PB_SOCKETCAND_FRAME || kind == PB_SOCKETCAND_BAD);
    if (kind == PB_SOCKETCAND_FRAME) {
        char *text = malloc(PB_SOCKETCAND_SEND_MAX);
        PB_FUZZ_CHECK(text != NULL);
        PB_FUZZ_CHECK(f.len <= PB_SOCKETCAND_DATA_MAX);
        PB_FUZZ_CHECK(f.id <= (f.extended ? 0x1FFFFFFFu : 0x7FFu));
        const size_t n = pb_socketcand_format_send(text, f.id, f.data, f.len);
        PB_FUZZ_CHECK(n <= 43u && n >= sizeof "< send 000 0 >" - 1u);
        PB_FUZZ_CHECK(memcmp(text, "< send ", 7u) == 0 && text[n - 1u] == '>');
        free(text);
        pb_fuzz_plant((int)f.id);
    }
    (void)pb_socketcand_is_word(elem, S->elem_len, "ok");
    (void)pb_socketcand_channel_ok(elem); /* stops at the first NUL: an element may hold one */
    free(elem);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    pb_fuzz_in_t in = {data, size};
    uint8_t seed = pb_fuzz_u8(&in);
    pb_socketcand_scanner_t S;
    memset(&S, 0, sizeof S);
    if (seed == 0u) {
        seed = 0x5Au; /* xorshift has no way out of 0 */
    }
    while (in.n > 0u) {
        seed = xorshift8(seed);
        size_t len;
        const uint8_t *p = pb_fuzz_take(&in, (size_t)(seed % 64u) + 1u, &len);
        const uint8_t *gt = memchr(p, '>', len);
        if (gt != NULL) { /* the driver reads up to the first '>' only; the rest comes next read */
            const size_t cut = (size_t)(gt - p) + 1u;
            in.p -= len - cut;
            in.n += len - cut;
            len = cut;
        }
        char *chunk = malloc(len);
        PB_FUZZ_CHECK(chunk != NULL);
        memcpy(chunk, p, len);
        const unsigned bad_before = S.bad_pending;
        pb_socketcand_scan(&S, chunk, len);
        free(chunk);
        PB_FUZZ_CHECK(S.elem_len <= PB_SOCKETCAND_ELEMENT_MAX);
        PB_FUZZ_CHECK(S.bad_pending - bad_before <= len);
        if (S.elem_ready) {
            check_element(&S);
            S.elem_ready = false;
        }
        S.bad_pending = 0u; /* taken, as the driver takes it */
    }
    return 0;
}
