/*
 * pb_socketcand_proto.c - the socketcand wire text, without I/O; see pb_socketcand_proto.h.
 */
#include "pb_socketcand_proto.h"

#include <string.h>

#define TOKENS_MAX 5u
#define SFF_MASK 0x7FFu
#define EFF_MASK 0x1FFFFFFFu

typedef struct {
    const char *p;
    size_t n;
} tok_t;

static const char HEX_DIGITS[] = "0123456789ABCDEF";

static bool is_space(char c)
{
    return c == ' ' || c == '\t' || c == '\r' || c == '\n';
}

/* 0..15, or -1 when c is no hex digit (either case). */
static int hex_value(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    return -1;
}

static bool tok_is(const tok_t *t, const char *word)
{
    const size_t n = strlen(word);
    return t->n == n && memcmp(t->p, word, n) == 0;
}

/* Split s[0..len) at white space; returns the number of tokens, or
 * TOKENS_MAX + 1 when there are more than TOKENS_MAX (only the first
 * TOKENS_MAX are stored). */
static unsigned tokenize(const char *s, size_t len, tok_t tok[TOKENS_MAX])
{
    unsigned n = 0u;
    size_t i = 0u;
    while (i < len) {
        size_t start;
        if (is_space(s[i])) {
            ++i;
            continue;
        }
        if (n == TOKENS_MAX) {
            return TOKENS_MAX + 1u;
        }
        start = i;
        while (i < len && !is_space(s[i])) {
            ++i;
        }
        tok[n].p = &s[start];
        tok[n].n = i - start;
        ++n;
    }
    return n;
}

void pb_socketcand_scan(pb_socketcand_scanner_t *S, const char *p, size_t n)
{
    for (size_t i = 0u; i < n; ++i) {
        const char c = p[i];
        if (!S->in_elem) {
            if (c == '<') {
                if (S->garbage) {
                    S->bad_pending++;
                    S->garbage = false;
                }
                S->in_elem = true;
                S->elem_overlong = false;
                S->elem_len = 0u;
            } else if (c == '>') {
                S->bad_pending++; /* a '>' without its '<' ends a run of garbage */
                S->garbage = false;
            } else if (!is_space(c)) {
                S->garbage = true;
            }
        } else if (c == '>') {
            S->in_elem = false;
            if (S->elem_overlong) {
                S->bad_pending++;
            } else {
                S->elem_ready = true;
            }
        } else if (c == '<') {
            S->bad_pending++; /* the element so far is broken: start again here */
            S->elem_overlong = false;
            S->elem_len = 0u;
        } else if (S->elem_len < sizeof S->elem) {
            S->elem[S->elem_len++] = c;
        } else {
            S->elem_overlong = true;
        }
    }
}

/* SECONDS.USECONDS: digits, one '.', digits. */
static bool timestamp_ok(const tok_t *t)
{
    size_t i = 0u, before = 0u, after = 0u;
    while (i < t->n && t->p[i] >= '0' && t->p[i] <= '9') {
        ++i;
        ++before;
    }
    if (i >= t->n || t->p[i] != '.') {
        return false;
    }
    for (++i; i < t->n; ++i, ++after) {
        if (t->p[i] < '0' || t->p[i] > '9') {
            return false;
        }
    }
    return before > 0u && after > 0u;
}

/* `frame ID SECS.USECS [HEXDATA]` (n tokens, the first "frame") into *f. */
static bool parse_frame(const tok_t *tok, unsigned n, pb_socketcand_frame_t *f)
{
    uint32_t id = 0u;
    bool extended;
    size_t len = 0u;
    uint8_t data[PB_SOCKETCAND_DATA_MAX] = {0};
    if (n < 3u || n > 4u || tok[1].n < 1u || tok[1].n > 8u || !timestamp_ok(&tok[2])) {
        return false;
    }
    for (size_t i = 0u; i < tok[1].n; ++i) {
        const int v = hex_value(tok[1].p[i]);
        if (v < 0) {
            return false;
        }
        id = (id << 4) | (uint32_t)v; /* at most 8 digits: fits 32 bits */
    }
    extended = (tok[1].n == 8u);
    if (id > (extended ? EFF_MASK : SFF_MASK)) {
        return false;
    }
    if (n == 4u) {
        if (tok[3].n % 2u != 0u || tok[3].n > 2u * sizeof data) {
            return false;
        }
        len = tok[3].n / 2u;
        for (size_t i = 0u; i < len; ++i) {
            const int hi = hex_value(tok[3].p[2u * i]);
            const int lo = hex_value(tok[3].p[2u * i + 1u]);
            if (hi < 0 || lo < 0) {
                return false;
            }
            data[i] = (uint8_t)((hi << 4) | lo);
        }
    }
    f->id = id;
    f->extended = extended;
    f->len = (uint8_t)len;
    memcpy(f->data, data, len);
    return true;
}

pb_socketcand_kind_t pb_socketcand_element(const char *elem, size_t len, pb_socketcand_frame_t *f)
{
    tok_t tok[TOKENS_MAX];
    const unsigned n = tokenize(elem, len, tok);
    if (n == 1u && (tok_is(&tok[0], "ok") || tok_is(&tok[0], "echo") || tok_is(&tok[0], "hi"))) {
        return PB_SOCKETCAND_CHATTER;
    }
    if (n >= 1u && n <= TOKENS_MAX && tok_is(&tok[0], "frame") && parse_frame(tok, n, f)) {
        return PB_SOCKETCAND_FRAME;
    }
    return PB_SOCKETCAND_BAD;
}

bool pb_socketcand_is_word(const char *elem, size_t len, const char *word)
{
    tok_t tok[TOKENS_MAX];
    return tokenize(elem, len, tok) == 1u && tok_is(&tok[0], word);
}

/* The low `digits` hex digits of v, most significant first, upper case. */
static size_t put_hex(char *out, uint32_t v, unsigned digits)
{
    for (unsigned i = 0u; i < digits; ++i) {
        out[i] = HEX_DIGITS[(v >> (4u * (digits - 1u - i))) & 0x0Fu];
    }
    return digits;
}

size_t pb_socketcand_format_send(char out[PB_SOCKETCAND_SEND_MAX], uint32_t can_id, const uint8_t *data,
                                 unsigned len)
{
    const uint32_t id = can_id & EFF_MASK;
    size_t n = sizeof "< send " - 1u;
    if (len > PB_SOCKETCAND_DATA_MAX) {
        len = PB_SOCKETCAND_DATA_MAX; /* the most a classic frame carries; the application never sends more */
    }
    memcpy(out, "< send ", n);
    n += put_hex(&out[n], id, (id > SFF_MASK) ? 8u : 3u);
    out[n++] = ' ';
    out[n++] = (char)('0' + len);
    for (unsigned i = 0u; i < len; ++i) {
        out[n++] = ' ';
        n += put_hex(&out[n], data[i], 2u);
    }
    out[n++] = ' ';
    out[n++] = '>';
    return n;
}

bool pb_socketcand_channel_ok(const char *ch)
{
    const size_t n = strlen(ch);
    if (n < 1u || n > PB_SOCKETCAND_CHANNEL_MAX) {
        return false;
    }
    for (size_t i = 0u; i < n; ++i) {
        if (ch[i] <= ' ' || ch[i] > '~' || ch[i] == '<' || ch[i] == '>') {
            return false;
        }
    }
    return true;
}
