/*
 * Host unit tests of firmware_esp32/core: known answers, the shared vectors in
 * core/vectors/frames.txt, counter accumulation and the command parser.
 * Prints "N passed, N failed" and exits non-zero on any failure.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tombo_proto.h"

static int passed;
static int failed;

#define CHECK(cond)                                                                 \
    do {                                                                            \
        if (cond) {                                                                 \
            ++passed;                                                               \
        } else {                                                                    \
            ++failed;                                                               \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond); \
        }                                                                           \
    } while (0)

static void test_crc_known_answer(void)
{
    const uint8_t check[] = "123456789";
    CHECK(tombo_crc16(check, 9) == 0x29B1u);
    CHECK(tombo_crc16(check, 0) == 0xFFFFu);
}

static void cobs_case(const uint8_t *in, size_t n, const uint8_t *want, size_t want_n)
{
    uint8_t out[600];
    uint8_t back[600];
    int err = -1;
    size_t w = tombo_cobs_encode(in, n, out, sizeof out);
    CHECK(w == want_n);
    CHECK(w == want_n && memcmp(out, want, want_n) == 0);
    for (size_t i = 0; i < w; ++i) {
        CHECK(out[i] != 0u);
    }
    size_t r = tombo_cobs_decode(out, w, back, sizeof back, &err);
    CHECK(err == TOMBO_OK);
    CHECK(r == n && memcmp(back, in, n) == 0);
}

static void test_cobs_known_answers(void)
{
    /* Examples from Cheshire & Baker's COBS paper as usually tabulated. */
    const uint8_t a[] = {0x00};
    const uint8_t a_w[] = {0x01, 0x01};
    const uint8_t b[] = {0x00, 0x00};
    const uint8_t b_w[] = {0x01, 0x01, 0x01};
    const uint8_t c[] = {0x11, 0x22, 0x00, 0x33};
    const uint8_t c_w[] = {0x03, 0x11, 0x22, 0x02, 0x33};
    const uint8_t d[] = {0x11, 0x00, 0x00, 0x00};
    const uint8_t d_w[] = {0x02, 0x11, 0x01, 0x01, 0x01};
    cobs_case(a, sizeof a, a_w, sizeof a_w);
    cobs_case(b, sizeof b, b_w, sizeof b_w);
    cobs_case(c, sizeof c, c_w, sizeof c_w);
    cobs_case(d, sizeof d, d_w, sizeof d_w);

    uint8_t run[254];
    uint8_t run_w[256];
    for (size_t i = 0; i < sizeof run; ++i) {
        run[i] = (uint8_t)(i + 1u);
        run_w[i + 1u] = (uint8_t)(i + 1u);
    }
    run_w[0] = 0xFF;
    run_w[255] = 0x01;
    cobs_case(run, sizeof run, run_w, sizeof run_w);

    uint8_t small[2];
    CHECK(tombo_cobs_encode(c, sizeof c, small, sizeof small) == 0u);
}

static int hexval(int ch)
{
    if (ch >= '0' && ch <= '9') {
        return ch - '0';
    }
    if (ch >= 'a' && ch <= 'f') {
        return ch - 'a' + 10;
    }
    return -1;
}

static size_t parse_hex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    while (*s == ' ') {
        ++s;
    }
    while (hexval(s[0]) >= 0 && hexval(s[1]) >= 0 && n < cap) {
        out[n++] = (uint8_t)(hexval(s[0]) * 16 + hexval(s[1]));
        s += 2;
    }
    return n;
}

/* Four per-rotor values then the trailing byte, as counts and index vectors list them. */
static uint8_t fill_rotors(int32_t out[4], const long long *v)
{
    for (int i = 0; i < 4; ++i) {
        out[i] = (int32_t)v[i];
    }
    return (uint8_t)v[4];
}

static void fill_fields(struct tombo_frame *f, const long long *v, int nv)
{
    switch (f->type) {
    case TOMBO_TYPE_COUNTS:
        CHECK(nv == 5);
        f->body.counts.flags = fill_rotors(f->body.counts.counts, v);
        break;
    case TOMBO_TYPE_HELLO:
        CHECK(nv == 6);
        f->body.hello.fw_major = (uint8_t)v[0];
        f->body.hello.fw_minor = (uint8_t)v[1];
        f->body.hello.ppr = (uint16_t)v[2];
        f->body.hello.rate_hz = (uint16_t)v[3];
        f->body.hello.n_rotors = (uint8_t)v[4];
        f->body.hello.flags = (uint8_t)v[5];
        break;
    case TOMBO_TYPE_STATUS:
        CHECK(nv == 3);
        f->body.status.code = (uint8_t)v[0];
        f->body.status.arg = (uint8_t)v[1];
        f->body.status.value = (uint32_t)v[2];
        break;
    case TOMBO_CMD_SET_RATE:
        f->body.rate_hz = (uint16_t)v[0];
        break;
    case TOMBO_CMD_SET_PPR:
        f->body.ppr = (uint16_t)v[0];
        break;
    case TOMBO_CMD_PING:
        f->body.token = (uint32_t)v[0];
        break;
    case TOMBO_TYPE_INDEX:
        CHECK(nv == 5);
        f->body.index.valid = fill_rotors(f->body.index.latched, v);
        break;
    case TOMBO_CMD_INDEX_ENABLE:
        CHECK(nv == 1);
        f->body.index_on = (uint8_t)v[0];
        break;
    default:
        CHECK(nv == 0);
        break;
    }
}

static int frames_equal(const struct tombo_frame *a, const struct tombo_frame *b)
{
    uint8_t wa[TOMBO_MAX_WIRE];
    uint8_t wb[TOMBO_MAX_WIRE];
    size_t na = tombo_encode_frame(a, wa, sizeof wa);
    size_t nb = tombo_encode_frame(b, wb, sizeof wb);
    return na != 0u && na == nb && memcmp(wa, wb, na) == 0;
}

static void test_shared_vectors(const char *path)
{
    FILE *fp = fopen(path, "r");
    char line[1024];
    int good = 0;
    int bad = 0;
    CHECK(fp != NULL);
    if (fp == NULL) {
        return;
    }
    while (fgets(line, sizeof line, fp) != NULL) {
        char *colon = strchr(line, ':');
        uint8_t want[TOMBO_MAX_WIRE + 8];
        if (line[0] == '#' || colon == NULL) {
            continue;
        }
        size_t want_n = parse_hex(colon + 1, want, sizeof want);
        *colon = '\0';
        if (line[0] == '!') {
            char name[128];
            int expect = 0;
            struct tombo_frame f;
            memset(&f, 0xA5, sizeof f);
            struct tombo_frame untouched = f;
            CHECK(sscanf(line, "!%127s %d", name, &expect) == 2);
            int err = tombo_decode_frame(want, want_n, &f);
            if (err != expect) {
                fprintf(stderr, "vector %s: error %d, expected %d\n", name, err, expect);
            }
            CHECK(err == expect);
            CHECK(memcmp(&f, &untouched, sizeof f) == 0);
            ++bad;
            continue;
        }
        char *tok = strtok(line, " ");
        const char *name = tok;
        long long v[16];
        int nv = 0;
        while ((tok = strtok(NULL, " \n")) != NULL && nv < 16) {
            v[nv++] = strtoll(tok, NULL, 10);
        }
        CHECK(nv >= 3);
        struct tombo_frame f;
        memset(&f, 0, sizeof f);
        f.version = TOMBO_PROTO_VERSION;
        f.type = (uint8_t)v[0];
        f.seq = (uint16_t)v[1];
        f.t_us = (uint32_t)v[2];
        fill_fields(&f, v + 3, nv - 3);

        uint8_t wire[TOMBO_MAX_WIRE];
        size_t n = tombo_encode_frame(&f, wire, sizeof wire);
        int same = n == want_n && memcmp(wire, want, n) == 0;
        if (!same) {
            fprintf(stderr, "vector %s: C encoding differs from the shared bytes\n", name);
        }
        CHECK(same);
        struct tombo_frame back;
        CHECK(tombo_decode_frame(want, want_n, &back) == TOMBO_OK);
        CHECK(frames_equal(&back, &f));
        /* Without the trailing delimiter it decodes too. */
        CHECK(tombo_decode_frame(want, want_n - 1u, &back) == TOMBO_OK);
        ++good;
    }
    fclose(fp);
    CHECK(good >= 10);
    CHECK(bad >= 5);
}

static void test_accumulator_wraps(void)
{
    struct tombo_accum acc;
    tombo_accum_init(&acc, 32000);
    /* Forward across the int16 wrap: 32000 -> -32000 is +1536 counts. */
    CHECK(tombo_accum_sample(&acc, -32000) == 1536);
    CHECK(tombo_accum_sample(&acc, -31000) == 2536);
    /* Backwards (a CCW rotor) across the wrap again. */
    CHECK(tombo_accum_sample(&acc, 32000) == 0);
    CHECK(tombo_accum_sample(&acc, 31999) == -1);
    CHECK(tombo_accum_sample(&acc, 31998) == -2);

    /* Many revolutions at 7500 rpm, 2048 PPR, 50 Hz: 20480 counts a sample. */
    tombo_accum_init(&acc, 0);
    int16_t raw = 0;
    int32_t total = 0;
    for (int i = 0; i < 200000; ++i) {
        raw = (int16_t)(uint16_t)((uint16_t)raw + 20480u);
        total = tombo_accum_sample(&acc, raw);
    }
    /* 200000 * 20480 = 4096000000 counts: wrapped once through int32. */
    CHECK(total == (int32_t)(4096000000LL - 4294967296LL));

    /* Watch-point overflow: the counter hit +30000 and was cleared. */
    tombo_accum_init(&acc, 0);
    CHECK(tombo_accum_sample(&acc, 29000) == 29000);
    tombo_accum_overflow(&acc, 30000);
    CHECK(tombo_accum_sample(&acc, 500) == 30500);
    /* Down from 500 to the -30000 watch point, cleared, then at -100. */
    tombo_accum_overflow(&acc, -30000);
    CHECK(tombo_accum_sample(&acc, -100) == 30500 - 30500 - 100);
}

static size_t make_cmd(uint8_t type, uint32_t value, uint8_t *wire)
{
    struct tombo_frame f;
    memset(&f, 0, sizeof f);
    f.version = TOMBO_PROTO_VERSION;
    f.type = type;
    f.seq = 1;
    if (type == TOMBO_CMD_SET_RATE) {
        f.body.rate_hz = (uint16_t)value;
    } else if (type == TOMBO_CMD_SET_PPR) {
        f.body.ppr = (uint16_t)value;
    } else if (type == TOMBO_CMD_INDEX_ENABLE) {
        f.body.index_on = (uint8_t)value;
    } else {
        f.body.token = value;
    }
    return tombo_encode_frame(&f, wire, TOMBO_MAX_WIRE);
}

/*
 * A PCNT unit that resets to 0 at +-limit, read by the sampler while the overflow interrupt is
 * delayed by 0..3 samples (masked by the sampler's critical section, or just late): every delta must
 * be the true motion, with no spike of a whole limit, forwards and backwards.
 */
static void test_counter_read_survives_a_late_overflow_interrupt(void)
{
    const int32_t limit = 30000;
    for (int dir = -1; dir <= 1; dir += 2) {
        for (int32_t speed = 1; speed < limit / 2; speed = speed * 3 + 7) {
            for (int delay = 0; delay <= 3; ++delay) {
                int32_t hw = 0;            /* the hardware counter */
                int32_t resets_hw = 0;     /* resets the hardware made */
                int32_t resets_isr = 0;    /* resets the ISR has reported */
                int pending_for[8] = {0};  /* samples each unreported reset still waits */
                int n_pending = 0;
                struct tombo_counter c;
                tombo_counter_init(&c, limit, hw, resets_isr);
                int32_t prev = 0;
                bool ok = true;
                for (int k = 0; k < 400 && ok; ++k) {
                    hw += dir * speed;
                    if (hw >= limit || hw <= -limit) {
                        hw -= (hw > 0 ? limit : -limit);
                        resets_hw += hw >= 0 && dir > 0 ? 1 : -1;
                        if (n_pending < 8) {
                            pending_for[n_pending++] = delay;
                        }
                    }
                    /* interrupts whose delay has run out are handled before this read */
                    for (int i = 0; i < n_pending;) {
                        if (pending_for[i] == 0) {
                            resets_isr += dir;
                            pending_for[i] = pending_for[--n_pending];
                        } else {
                            pending_for[i]--;
                            ++i;
                        }
                    }
                    int32_t total = tombo_counter_read(&c, hw, resets_isr);
                    ok = (total - prev) == dir * speed;
                    prev = total;
                }
                (void)resets_hw;
                CHECK(ok);
            }
        }
    }
}

static void test_glitch_filter_and_rate_limits_follow_the_hardware(void)
{
    CHECK(tombo_glitch_ns(2048u, 7500u) == 976u);                /* half of a 1953 ns level */
    CHECK(tombo_glitch_ns(48u, 7500u) == TOMBO_GLITCH_MAX_NS);   /* 41666 ns asked: clamped */
    CHECK(tombo_glitch_ns(100u, 7500u) == TOMBO_GLITCH_MAX_NS);
    CHECK(tombo_reads_per_frame(50u) == 4u && tombo_reads_per_frame(1000u) == 1u && tombo_reads_per_frame(150u) == 2u);
    CHECK(tombo_max_rate_hz(921600u) == 3072u);                  /* 30-byte frames, 10 bits a byte */
    CHECK(tombo_max_rate_hz(115200u) == 384u);
    struct tombo_board b;
    tombo_board_init(&b);
    b.max_rate_hz = tombo_max_rate_hz(115200u);
    uint8_t wire[TOMBO_MAX_WIRE];
    struct tombo_frame cmd = {.version = TOMBO_PROTO_VERSION, .type = TOMBO_CMD_SET_RATE, .seq = 1u, .t_us = 0u};
    cmd.body.rate_hz = 1000u;
    size_t n = tombo_encode_frame(&cmd, wire, sizeof wire);
    struct tombo_frame reply;
    bool has_reply = false;
    CHECK(tombo_board_handle_command(&b, wire, n - 1u, 0u, &reply, &has_reply) == TOMBO_ERR_BAUD);
    CHECK(has_reply && reply.type == TOMBO_TYPE_STATUS && reply.body.status.code == TOMBO_STATUS_NACK);
    CHECK(reply.body.status.value == TOMBO_ERR_BAUD && b.rate_hz == TOMBO_DEFAULT_RATE_HZ);
    tombo_board_status_frame(&b, 5u, TOMBO_STATUS_TX_OVERRUN, 0u, 17u, &reply);
    CHECK(reply.body.status.code == TOMBO_STATUS_TX_OVERRUN && reply.body.status.value == 17u);
}

static void test_command_parser(void)
{
    struct tombo_board board;
    struct tombo_frame reply;
    bool has_reply = false;
    uint8_t wire[TOMBO_MAX_WIRE];
    tombo_board_init(&board);
    CHECK(board.rate_hz == 50u && board.ppr == 2048u && board.hello_requested);

    size_t n = make_cmd(TOMBO_CMD_SET_RATE, 1000u, wire);
    CHECK(tombo_board_handle_command(&board, wire, n, 10u, &reply, &has_reply) == TOMBO_OK);
    CHECK(board.rate_hz == 1000u && has_reply);
    CHECK(reply.type == TOMBO_TYPE_STATUS && reply.body.status.code == TOMBO_STATUS_ACK);

    /* Out of range: NACK, no change. */
    n = make_cmd(TOMBO_CMD_SET_RATE, 0u, wire);
    CHECK(tombo_board_handle_command(&board, wire, n, 11u, &reply, &has_reply) == TOMBO_ERR_RANGE);
    CHECK(board.rate_hz == 1000u && reply.body.status.code == TOMBO_STATUS_NACK);
    n = make_cmd(TOMBO_CMD_SET_PPR, 2047u, wire);
    CHECK(tombo_board_handle_command(&board, wire, n, 12u, &reply, &has_reply) == TOMBO_ERR_RANGE);
    CHECK(board.ppr == 2048u);

    /* Corrupted: rejected, no reply, no side effects at all. */
    struct tombo_board before = board;
    n = make_cmd(TOMBO_CMD_SET_PPR, 48u, wire);
    wire[3] ^= 0x40u;
    CHECK(tombo_board_handle_command(&board, wire, n, 13u, &reply, &has_reply) == TOMBO_ERR_CRC);
    CHECK(!has_reply);
    CHECK(memcmp(&before, &board, sizeof board) == 0);
    CHECK(tombo_board_handle_command(&board, wire, 1u, 13u, &reply, &has_reply) != TOMBO_OK);
    CHECK(memcmp(&before, &board, sizeof board) == 0);

    n = make_cmd(TOMBO_CMD_SET_PPR, 48u, wire);
    CHECK(tombo_board_handle_command(&board, wire, n, 14u, &reply, &has_reply) == TOMBO_OK);
    CHECK(board.ppr == 48u && board.config_changed);

    n = make_cmd(TOMBO_CMD_PING, 0xCAFEF00Du, wire);
    CHECK(tombo_board_handle_command(&board, wire, n, 15u, &reply, &has_reply) == TOMBO_OK);
    CHECK(reply.body.status.code == TOMBO_STATUS_PONG && reply.body.status.value == 0xCAFEF00Du);

    n = make_cmd(TOMBO_CMD_HELLO, 0u, wire);
    CHECK(tombo_board_handle_command(&board, wire, n, 16u, &reply, &has_reply) == TOMBO_OK);
    CHECK(reply.type == TOMBO_TYPE_HELLO && reply.body.hello.ppr == 48u && reply.body.hello.rate_hz == 1000u);

    /* The next counts frame carries config-changed once. */
    int32_t counts[4] = {1, 2, 3, 4};
    struct tombo_frame cf;
    tombo_board_counts_frame(&board, 20u, counts, 0u, &cf);
    CHECK((cf.body.counts.flags & TOMBO_FLAG_CONFIG_CHANGED) != 0u);
    uint16_t seq = cf.seq;
    tombo_board_counts_frame(&board, 21u, counts, 0u, &cf);
    CHECK((cf.body.counts.flags & TOMBO_FLAG_CONFIG_CHANGED) == 0u);
    CHECK(cf.seq == (uint16_t)(seq + 1u));

    /* A board frame sent to the board is refused. */
    n = tombo_encode_frame(&cf, wire, sizeof wire);
    CHECK(tombo_board_handle_command(&board, wire, n, 22u, &reply, &has_reply) == TOMBO_ERR_TYPE);
}

static uint32_t rng_state = 12345u;
static uint32_t rng(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return rng_state;
}

static void test_random_round_trip_and_garbage(void)
{
    for (int i = 0; i < 20000; ++i) {
        struct tombo_frame f;
        struct tombo_frame back;
        memset(&f, 0, sizeof f);
        f.version = 1;
        f.type = TOMBO_TYPE_COUNTS;
        f.seq = (uint16_t)rng();
        f.t_us = rng();
        for (int k = 0; k < 4; ++k) {
            f.body.counts.counts[k] = (int32_t)(rng() % 2u ? (int32_t)(rng() & 0x7FFFFFFFu) : -(int32_t)(rng() & 0x7FFFFFFFu));
        }
        f.body.counts.flags = (uint8_t)rng();
        uint8_t wire[TOMBO_MAX_WIRE];
        size_t n = tombo_encode_frame(&f, wire, sizeof wire);
        CHECK(n > 0u && wire[n - 1u] == 0u);
        if (tombo_decode_frame(wire, n, &back) != TOMBO_OK || !frames_equal(&f, &back)) {
            CHECK(0);
        }
        /* Random garbage never crashes the decoder and never decodes as this frame by chance. */
        uint8_t junk[40];
        size_t jn = (size_t)(rng() % sizeof junk);
        for (size_t k = 0; k < jn; ++k) {
            junk[k] = (uint8_t)rng();
        }
        (void)tombo_decode_frame(junk, jn, &back);
    }
    ++passed;
}

/*
 * The index latch: taken by the index interrupt between two counter reads, converted before the second
 * one, it is the cumulative count at the pulse -- also when the PCNT unit reset at its limit between the
 * latch and the read, and when it reset before the latch with its overflow interrupt still pending.
 */
static void test_index_latch_between_reads(void)
{
    struct tombo_counter c;
    struct tombo_index index = {{0, 0, 0, 0}, 0u};
    /* Steps of less than half the limit between reads, as the sampler guarantees (TOMBO_MIN_READ_HZ). */
    tombo_counter_init(&c, 15000, 5000, 0);
    CHECK(tombo_counter_read(&c, 10000, 0) == 5000);
    /* Latched at raw 14990; the unit then reaches +limit, resets to 0 (resets_total 1), read at 2000. */
    struct tombo_latch late = {14990, 0, true};
    tombo_index_take(&index, 2u, &c, &late);
    CHECK(index.latched[2] == 9990 && index.valid == 0x04u);
    CHECK(tombo_counter_read(&c, 2000, 1) == 12000);
    CHECK(tombo_counter_read(&c, 9000, 1) == 19000);
    CHECK(tombo_counter_read(&c, 12000, 1) == 22000);
    /* Latched at raw 100 after a reset whose interrupt has not run (resets_total still 1). */
    struct tombo_latch early = {100, 1, true};
    tombo_index_take(&index, 0u, &c, &early);
    CHECK(tombo_counter_read(&c, 400, 2) == 25400);
    CHECK(index.latched[0] == 25100 && index.valid == 0x05u);
    /* Not pending: nothing changes. */
    struct tombo_latch none = {7, 2, false};
    tombo_index_take(&index, 1u, &c, &none);
    CHECK(index.valid == 0x05u && index.latched[1] == 0);
    /* Peeking does not count: the next read is unchanged by it. */
    CHECK(tombo_counter_peek(&c, 900, 2) == 25900 && tombo_counter_read(&c, 900, 2) == 25900);
    ++passed;
}

static void test_index_frames_only_when_asked_and_wired(void)
{
    struct tombo_board board;
    struct tombo_frame reply;
    bool has_reply = false;
    uint8_t wire[TOMBO_MAX_WIRE];
    tombo_board_init(&board);
    CHECK(!board.index_wired && !board.index_enabled);
    size_t n = make_cmd(TOMBO_CMD_INDEX_ENABLE, 1u, wire);
    /* No index channels: refused, so the station keeps to the hub rule. */
    CHECK(tombo_board_handle_command(&board, wire, n, 1u, &reply, &has_reply) == TOMBO_ERR_TYPE);
    CHECK(has_reply && reply.body.status.code == TOMBO_STATUS_NACK && !board.index_enabled);
    board.index_wired = true;
    CHECK(tombo_board_handle_command(&board, wire, n, 2u, &reply, &has_reply) == TOMBO_OK);
    CHECK(reply.body.status.code == TOMBO_STATUS_ACK && board.index_enabled);
    n = make_cmd(TOMBO_CMD_INDEX_ENABLE, 2u, wire);
    CHECK(tombo_board_handle_command(&board, wire, n, 3u, &reply, &has_reply) == TOMBO_ERR_RANGE);
    CHECK(board.index_enabled);
    n = make_cmd(TOMBO_CMD_INDEX_ENABLE, 0u, wire);
    CHECK(tombo_board_handle_command(&board, wire, n, 4u, &reply, &has_reply) == TOMBO_OK && !board.index_enabled);
    tombo_board_hello_frame(&board, 5u, &reply);
    CHECK(reply.body.hello.flags == (TOMBO_HELLO_X4 | TOMBO_HELLO_INDEX));
    struct tombo_index index = {{8192, -8192, 1, 2}, 0x0Fu};
    struct tombo_frame f;
    struct tombo_frame back;
    tombo_board_index_frame(&board, 6u, &index, &f);
    n = tombo_encode_frame(&f, wire, sizeof wire);
    CHECK(n > 0u && tombo_decode_frame(wire, n, &back) == TOMBO_OK && back.type == TOMBO_TYPE_INDEX);
    CHECK(back.body.index.latched[1] == -8192 && back.body.index.valid == 0x0Fu && back.t_us == 6u);
    ++passed;
}

int main(int argc, char **argv)
{
    const char *vectors = argc > 1 ? argv[1] : "../core/vectors/frames.txt";
    test_crc_known_answer();
    test_cobs_known_answers();
    test_shared_vectors(vectors);
    test_accumulator_wraps();
    test_counter_read_survives_a_late_overflow_interrupt();
    test_glitch_filter_and_rate_limits_follow_the_hardware();
    test_command_parser();
    test_index_latch_between_reads();
    test_index_frames_only_when_asked_and_wired();
    test_random_round_trip_and_garbage();
    printf("%d passed, %d failed\n", passed, failed);
    return failed == 0 ? 0 : 1;
}
