/*
 * test_socketcand_proto.c - unit tests of firmware/ports/posix/pb_socketcand_proto.c:
 * the socketcand element scanner, the `< frame ... >` reader and the
 * `< send ... >` writer, well-formed and malformed input. One function per
 * behaviour. Built and run by tests/test_socketcand_proto_c.py (gcc and
 * clang, strict flags, plain and under ASan/UBSan).
 */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "pb_socketcand_proto.h"
#include "pb_test.h"

/* What a stream of text gives, fed as the link driver feeds it: up to and
 * including each '>' at a time (or in pieces of `step` bytes, whichever is
 * shorter), every complete element classified at once. */
typedef struct {
    unsigned frames;
    unsigned chatter;
    unsigned bad; /* elements that do not parse + what the scanner dropped */
    pb_socketcand_frame_t last;
} tally_t;

static tally_t feed_text(pb_socketcand_scanner_t *S, const char *text, size_t step)
{
    tally_t t;
    size_t i = 0u;
    const size_t n = strlen(text);
    memset(&t, 0, sizeof t);
    while (i < n) {
        size_t k = 0u;
        while (i + k < n && k < step) {
            ++k;
            if (text[i + k - 1u] == '>') {
                break;
            }
        }
        pb_socketcand_scan(S, &text[i], k);
        i += k;
        if (S->elem_ready) {
            pb_socketcand_frame_t f;
            S->elem_ready = false;
            switch (pb_socketcand_element(S->elem, S->elem_len, &f)) {
            case PB_SOCKETCAND_FRAME:
                t.frames++;
                t.last = f;
                break;
            case PB_SOCKETCAND_CHATTER:
                t.chatter++;
                break;
            default:
                t.bad++;
                break;
            }
        }
        t.bad += S->bad_pending;
        S->bad_pending = 0u;
    }
    return t;
}

static tally_t feed_once(const char *text)
{
    pb_socketcand_scanner_t S;
    memset(&S, 0, sizeof S);
    return feed_text(&S, text, (size_t)-1);
}

static pb_socketcand_kind_t kind_of(const char *body, pb_socketcand_frame_t *f)
{
    return pb_socketcand_element(body, strlen(body), f);
}

static bool is_bad(const char *body)
{
    pb_socketcand_frame_t f;
    memset(&f, 0xA5, sizeof f);
    return kind_of(body, &f) == PB_SOCKETCAND_BAD && f.id == 0xA5A5A5A5u; /* and *f untouched */
}

/* ---- frames ----------------------------------------------------------------- */

static void a_standard_frame_is_read_with_its_data(void)
{
    pb_socketcand_frame_t f;
    PB_CHECK_EQ(kind_of(" frame 123 1712345678.123456 1AFF ", &f), PB_SOCKETCAND_FRAME);
    PB_CHECK_EQ(f.id, 0x123u);
    PB_CHECK(!f.extended);
    PB_CHECK_EQ(f.len, 2u);
    PB_CHECK_EQ(f.data[0], 0x1Au);
    PB_CHECK_EQ(f.data[1], 0xFFu);
}

static void eight_id_digits_make_an_extended_id_and_fewer_a_standard_one(void)
{
    pb_socketcand_frame_t f;
    PB_CHECK_EQ(kind_of(" frame 1ABCDEF0 1.5 010203 ", &f), PB_SOCKETCAND_FRAME);
    PB_CHECK(f.extended);
    PB_CHECK_EQ(f.id, 0x1ABCDEF0u);
    PB_CHECK_EQ(f.len, 3u);
    PB_CHECK_EQ(kind_of(" frame 00000123 1.5 ", &f), PB_SOCKETCAND_FRAME);
    PB_CHECK(f.extended);
    PB_CHECK_EQ(f.id, 0x123u);
    PB_CHECK_EQ(kind_of(" frame 0000123 1.5 ", &f), PB_SOCKETCAND_FRAME); /* 7 digits */
    PB_CHECK(!f.extended);
    PB_CHECK_EQ(kind_of(" frame 7 1.5 ", &f), PB_SOCKETCAND_FRAME);
    PB_CHECK_EQ(f.id, 7u);
    PB_CHECK_EQ(kind_of(" frame 1FFFFFFF 1.5 ", &f), PB_SOCKETCAND_FRAME);
    PB_CHECK_EQ(f.id, 0x1FFFFFFFu);
}

static void dlc_zero_is_written_with_two_spaces_and_read_as_no_data(void)
{
    pb_socketcand_frame_t f;
    PB_CHECK_EQ(kind_of(" frame 7FF 1712345678.124000  ", &f), PB_SOCKETCAND_FRAME);
    PB_CHECK_EQ(f.id, 0x7FFu);
    PB_CHECK_EQ(f.len, 0u);
}

static void hex_of_either_case_and_any_white_space_are_accepted(void)
{
    pb_socketcand_frame_t f;
    PB_CHECK_EQ(kind_of("frame\t7ff\r\n1.0  aBcD", &f), PB_SOCKETCAND_FRAME);
    PB_CHECK_EQ(f.id, 0x7FFu);
    PB_CHECK_EQ(f.len, 2u);
    PB_CHECK_EQ(f.data[0], 0xABu);
    PB_CHECK_EQ(f.data[1], 0xCDu);
}

static void eight_data_bytes_are_the_most(void)
{
    pb_socketcand_frame_t f;
    PB_CHECK_EQ(kind_of(" frame 010 1.0 0001020304050607 ", &f), PB_SOCKETCAND_FRAME);
    PB_CHECK_EQ(f.len, 8u);
    PB_CHECK_EQ(f.data[7], 7u);
    PB_CHECK(is_bad(" frame 010 1.0 000102030405060708 "));
}

static void ids_out_of_range_or_not_hex_are_bad(void)
{
    PB_CHECK(is_bad(" frame 800 1.0 00 "));       /* standard id > 7FF */
    PB_CHECK(is_bad(" frame 20000000 1.0 00 "));  /* extended id > 1FFFFFFF */
    PB_CHECK(is_bad(" frame FFFFFFFF 1.0 00 "));
    PB_CHECK(is_bad(" frame 123456789 1.0 00 ")); /* 9 digits */
    PB_CHECK(is_bad(" frame 12G 1.0 00 "));
    PB_CHECK(is_bad(" frame -1 1.0 00 "));
}

static void bad_timestamps_are_bad(void)
{
    PB_CHECK(is_bad(" frame 123 1712345678 00 ")); /* no '.' */
    PB_CHECK(is_bad(" frame 123 .5 00 "));
    PB_CHECK(is_bad(" frame 123 5. 00 "));
    PB_CHECK(is_bad(" frame 123 1.2.3 00 "));
    PB_CHECK(is_bad(" frame 123 1.x 00 "));
    PB_CHECK(is_bad(" frame 123 -1.5 00 "));
}

static void odd_or_non_hex_data_is_bad(void)
{
    PB_CHECK(is_bad(" frame 123 1.0 ABC "));
    PB_CHECK(is_bad(" frame 123 1.0 0G "));
    PB_CHECK(is_bad(" frame 123 1.0 G0 "));
    PB_CHECK(is_bad(" frame 123 1.0 01 02 ")); /* bytes with spaces: protocol.md's, not the daemon's */
}

static void missing_or_extra_tokens_are_bad(void)
{
    PB_CHECK(is_bad(" frame "));
    PB_CHECK(is_bad(" frame 123 "));
    PB_CHECK(is_bad(" frame 123 1.0 00 11 22 33 44 ")); /* more tokens than the tokenizer keeps */
    PB_CHECK(is_bad(""));
    PB_CHECK(is_bad("   "));
}

static void other_elements_are_bad_and_only_ok_echo_hi_are_chatter(void)
{
    pb_socketcand_frame_t f;
    PB_CHECK_EQ(kind_of(" ok ", &f), PB_SOCKETCAND_CHATTER);
    PB_CHECK_EQ(kind_of(" echo ", &f), PB_SOCKETCAND_CHATTER);
    PB_CHECK_EQ(kind_of("hi", &f), PB_SOCKETCAND_CHATTER);
    PB_CHECK(is_bad(" ok ok "));
    PB_CHECK(is_bad(" OK "));
    PB_CHECK(is_bad(" error 123 1.0 "));
    PB_CHECK(is_bad(" fdframe 123 00 1.0 01 "));
    PB_CHECK(is_bad(" FRAME 123 1.0 00 "));
    PB_CHECK(is_bad(" frames 123 1.0 00 "));
}

static void the_length_given_is_the_length_read(void)
{
    /* "frame 1 1.0 00" cut before its data: no NUL is needed, nothing past len is read. */
    static const char text[] = " frame 1 1.0 00 trailing";
    pb_socketcand_frame_t f;
    PB_CHECK_EQ(pb_socketcand_element(text, 12u, &f), PB_SOCKETCAND_FRAME);
    PB_CHECK_EQ(f.len, 0u);
    PB_CHECK_EQ(pb_socketcand_element(text, 15u, &f), PB_SOCKETCAND_FRAME);
    PB_CHECK_EQ(f.len, 1u);
    PB_CHECK_EQ(pb_socketcand_element(text, 14u, &f), PB_SOCKETCAND_BAD); /* "0": odd */
}

static void is_word_wants_exactly_that_one_token(void)
{
    PB_CHECK(pb_socketcand_is_word(" hi ", 4u, "hi"));
    PB_CHECK(pb_socketcand_is_word("ok", 2u, "ok"));
    PB_CHECK(!pb_socketcand_is_word(" hi there ", 10u, "hi"));
    PB_CHECK(!pb_socketcand_is_word(" his ", 5u, "hi"));
    PB_CHECK(!pb_socketcand_is_word(" h ", 3u, "hi"));
    PB_CHECK(!pb_socketcand_is_word("  ", 2u, "hi"));
}

/* ---- the scanner ------------------------------------------------------------ */

static void elements_are_found_whatever_the_read_boundaries(void)
{
    static const char text[] = "< hi >< ok >  < frame 010 1.0 01 >\n< frame 011 2.0 0203 >";
    for (size_t step = 1u; step <= sizeof text; ++step) {
        pb_socketcand_scanner_t S;
        tally_t t;
        memset(&S, 0, sizeof S);
        t = feed_text(&S, text, step);
        PB_CHECK_EQ(t.chatter, 2u);
        PB_CHECK_EQ(t.frames, 2u);
        PB_CHECK_EQ(t.bad, 0u);
        PB_CHECK_EQ(t.last.id, 0x11u);
        PB_CHECK_EQ(t.last.len, 2u);
        PB_CHECK(!S.in_elem && !S.garbage);
    }
}

static void a_split_element_waits_for_its_end(void)
{
    pb_socketcand_scanner_t S;
    tally_t t;
    memset(&S, 0, sizeof S);
    t = feed_text(&S, "< frame 123 1.0", (size_t)-1);
    PB_CHECK_EQ(t.frames + t.bad, 0u);
    PB_CHECK(S.in_elem && !S.elem_ready);
    t = feed_text(&S, " 7F >", (size_t)-1);
    PB_CHECK_EQ(t.frames, 1u);
    PB_CHECK_EQ(t.last.data[0], 0x7Fu);
}

static void garbage_outside_elements_counts_once_per_run(void)
{
    pb_socketcand_scanner_t S;
    tally_t t;
    memset(&S, 0, sizeof S);
    t = feed_text(&S, "junk more junk< ok >", (size_t)-1);
    PB_CHECK_EQ(t.bad, 1u);
    PB_CHECK_EQ(t.chatter, 1u);
    t = feed_text(&S, "x", (size_t)-1); /* a run still open: flagged, not yet counted */
    PB_CHECK_EQ(t.bad, 0u);
    PB_CHECK(S.garbage);
    t = feed_text(&S, "y< ok >", (size_t)-1);
    PB_CHECK_EQ(t.bad, 1u);
    PB_CHECK(!S.garbage);
    PB_CHECK_EQ(feed_once(" \t\r\n< ok > \n").bad, 0u); /* white space between elements is fine */
}

static void a_close_without_an_open_ends_a_run_of_garbage(void)
{
    tally_t t = feed_once("> abc > < ok >");
    PB_CHECK_EQ(t.bad, 2u);
    PB_CHECK_EQ(t.chatter, 1u);
}

static void an_open_inside_an_element_drops_the_part_before_it(void)
{
    tally_t t = feed_once("< frame 1 < frame 012 1.0 34 >");
    PB_CHECK_EQ(t.bad, 1u);
    PB_CHECK_EQ(t.frames, 1u);
    PB_CHECK_EQ(t.last.id, 0x12u);
}

static void an_overlong_element_is_dropped_at_its_end_and_the_next_one_read(void)
{
    char text[PB_SOCKETCAND_ELEMENT_MAX + 40];
    pb_socketcand_scanner_t S;
    tally_t t;
    memset(&S, 0, sizeof S);
    memset(text, 'x', sizeof text);
    text[0] = '<';
    text[sizeof text - 1u] = '\0';
    t = feed_text(&S, text, 7u);
    PB_CHECK_EQ(t.bad, 0u); /* still waiting for its '>' */
    PB_CHECK(S.elem_overlong);
    PB_CHECK_EQ(S.elem_len, (size_t)PB_SOCKETCAND_ELEMENT_MAX);
    t = feed_text(&S, "xx >< ok >", (size_t)-1);
    PB_CHECK_EQ(t.bad, 1u);
    PB_CHECK_EQ(t.chatter, 1u);
}

static void an_element_of_exactly_the_maximum_is_kept(void)
{
    char text[PB_SOCKETCAND_ELEMENT_MAX + 3];
    pb_socketcand_scanner_t S;
    memset(&S, 0, sizeof S);
    memset(text, ' ', sizeof text);
    text[0] = '<';
    memcpy(&text[1], "ok", 2u);
    text[PB_SOCKETCAND_ELEMENT_MAX + 1] = '>';
    text[PB_SOCKETCAND_ELEMENT_MAX + 2] = '\0';
    PB_CHECK_EQ(feed_text(&S, text, (size_t)-1).chatter, 1u);
    PB_CHECK_EQ(S.elem_len, (size_t)PB_SOCKETCAND_ELEMENT_MAX);
}

static void a_bad_element_among_good_ones_costs_one_and_nothing_else(void)
{
    tally_t t = feed_once("< frame 010 1.0 01 >< frame 800 1.0 01 >< error 1 2 >< frame 011 1.0 02 >");
    PB_CHECK_EQ(t.frames, 2u);
    PB_CHECK_EQ(t.bad, 2u);
    PB_CHECK_EQ(t.last.id, 0x11u);
}

/* ---- send ------------------------------------------------------------------- */

static bool formats_as(uint32_t id, const uint8_t *data, unsigned len, const char *want)
{
    char out[PB_SOCKETCAND_SEND_MAX + 1];
    size_t n;
    memset(out, '#', sizeof out);
    n = pb_socketcand_format_send(out, id, data, len);
    return n == strlen(want) && memcmp(out, want, n) == 0 && out[n] == '#';
}

static void send_writes_standard_ids_with_three_digits_and_upper_case_bytes(void)
{
    static const uint8_t d[8] = {0x1A, 0xFF, 0, 1, 2, 3, 4, 0xBC};
    PB_CHECK(formats_as(0x123u, d, 2u, "< send 123 2 1A FF >"));
    PB_CHECK(formats_as(0x7u, d, 0u, "< send 007 0 >"));
    PB_CHECK(formats_as(0x7FFu, d, 8u, "< send 7FF 8 1A FF 00 01 02 03 04 BC >"));
}

static void send_writes_larger_ids_as_extended_with_eight_digits(void)
{
    static const uint8_t d[1] = {0x5};
    PB_CHECK(formats_as(0x800u, d, 1u, "< send 00000800 1 05 >"));
    PB_CHECK(formats_as(0x1ABCDEF0u, d, 1u, "< send 1ABCDEF0 1 05 >"));
    PB_CHECK(formats_as(0xFFFFFFFFu, d, 0u, "< send 1FFFFFFF 0 >")); /* the low 29 bits */
}

static void send_cuts_more_than_eight_bytes_and_fits_its_buffer(void)
{
    static const uint8_t d[12] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11};
    char out[PB_SOCKETCAND_SEND_MAX];
    PB_CHECK(formats_as(0x10u, d, 12u, "< send 010 8 00 01 02 03 04 05 06 07 >"));
    PB_CHECK_EQ(pb_socketcand_format_send(out, 0x1FFFFFFFu, d, 255u), 43u); /* the longest */
    PB_CHECK(43u < PB_SOCKETCAND_SEND_MAX);
}

static void what_send_writes_the_frame_reader_reads_back(void)
{
    /* The hub turns `< send ID DLC B.. >` into `< frame ID TS HEX >`; build that
     * from what format_send wrote and read it back, for every length and id kind. */
    static const uint8_t d[8] = {0xDE, 0xAD, 0xBE, 0xEF, 0x00, 0x7F, 0x80, 0xFF};
    for (unsigned len = 0u; len <= 8u; ++len) {
        for (unsigned k = 0u; k < 2u; ++k) {
            const uint32_t id = k ? 0x1ABCDEF0u : 0x321u;
            char sent[PB_SOCKETCAND_SEND_MAX];
            char frame[96];
            size_t n = pb_socketcand_format_send(sent, id, d, len);
            size_t m = sizeof " frame " - 1u;
            size_t i = sizeof "< send " - 1u;
            pb_socketcand_frame_t f;
            memcpy(frame, " frame ", m);
            while (sent[i] != ' ') {
                frame[m++] = sent[i++];
            }
            memcpy(&frame[m], " 1.000000 ", 10u);
            m += 10u;
            i += 3u; /* " N " */
            for (unsigned b = 0u; b < len; ++b, i += 3u) {
                frame[m++] = sent[i];
                frame[m++] = sent[i + 1u];
            }
            frame[m++] = ' ';
            PB_CHECK(n >= 14u);
            PB_CHECK_EQ(pb_socketcand_element(frame, m, &f), PB_SOCKETCAND_FRAME);
            PB_CHECK_EQ(f.id, id);
            PB_CHECK_EQ(f.extended, k);
            PB_CHECK_EQ(f.len, len);
            PB_CHECK(memcmp(f.data, d, len) == 0);
        }
    }
}

/* ---- channel names ---------------------------------------------------------- */

static void channel_names_are_printable_without_space_or_brackets(void)
{
    char longest[PB_SOCKETCAND_CHANNEL_MAX + 2];
    PB_CHECK(pb_socketcand_channel_ok("vcan0"));
    PB_CHECK(pb_socketcand_channel_ok("~!"));
    PB_CHECK(!pb_socketcand_channel_ok(""));
    PB_CHECK(!pb_socketcand_channel_ok("vcan 0"));
    PB_CHECK(!pb_socketcand_channel_ok("a<b"));
    PB_CHECK(!pb_socketcand_channel_ok("a>b"));
    PB_CHECK(!pb_socketcand_channel_ok("tab\t"));
    PB_CHECK(!pb_socketcand_channel_ok("\x7f"));
    PB_CHECK(!pb_socketcand_channel_ok("\xc3\xa9"));
    memset(longest, 'c', sizeof longest);
    longest[PB_SOCKETCAND_CHANNEL_MAX] = '\0';
    PB_CHECK(pb_socketcand_channel_ok(longest));
    longest[PB_SOCKETCAND_CHANNEL_MAX] = 'c';
    longest[PB_SOCKETCAND_CHANNEL_MAX + 1] = '\0';
    PB_CHECK(!pb_socketcand_channel_ok(longest));
}

int main(void)
{
    PB_RUN(a_standard_frame_is_read_with_its_data);
    PB_RUN(eight_id_digits_make_an_extended_id_and_fewer_a_standard_one);
    PB_RUN(dlc_zero_is_written_with_two_spaces_and_read_as_no_data);
    PB_RUN(hex_of_either_case_and_any_white_space_are_accepted);
    PB_RUN(eight_data_bytes_are_the_most);
    PB_RUN(ids_out_of_range_or_not_hex_are_bad);
    PB_RUN(bad_timestamps_are_bad);
    PB_RUN(odd_or_non_hex_data_is_bad);
    PB_RUN(missing_or_extra_tokens_are_bad);
    PB_RUN(other_elements_are_bad_and_only_ok_echo_hi_are_chatter);
    PB_RUN(the_length_given_is_the_length_read);
    PB_RUN(is_word_wants_exactly_that_one_token);
    PB_RUN(elements_are_found_whatever_the_read_boundaries);
    PB_RUN(a_split_element_waits_for_its_end);
    PB_RUN(garbage_outside_elements_counts_once_per_run);
    PB_RUN(a_close_without_an_open_ends_a_run_of_garbage);
    PB_RUN(an_open_inside_an_element_drops_the_part_before_it);
    PB_RUN(an_overlong_element_is_dropped_at_its_end_and_the_next_one_read);
    PB_RUN(an_element_of_exactly_the_maximum_is_kept);
    PB_RUN(a_bad_element_among_good_ones_costs_one_and_nothing_else);
    PB_RUN(send_writes_standard_ids_with_three_digits_and_upper_case_bytes);
    PB_RUN(send_writes_larger_ids_as_extended_with_eight_digits);
    PB_RUN(send_cuts_more_than_eight_bytes_and_fits_its_buffer);
    PB_RUN(what_send_writes_the_frame_reader_reads_back);
    PB_RUN(channel_names_are_printable_without_space_or_brackets);
    return pb_test_summary();
}
