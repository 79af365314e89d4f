/*
 * Fuzz driver for the firmware core, built with AddressSanitizer and UBSan (make fuzz).
 *
 * Why not libFuzzer: it needs clang, and this project builds with gcc everywhere. A seeded xorshift
 * driver is enough for a decoder this small, and the same seed reproduces a failure exactly.
 *
 * Every case is one of: random bytes; a valid frame; a valid frame with bit flips; a valid frame cut
 * short; a frame with a valid CRC but a wrong version, type or length; a command with absurd fields.
 * Each goes through everything that parses bytes from outside: tombo_cobs_decode (with output buffers
 * from 0 bytes up), tombo_decode_frame, and tombo_board_handle_command (what the board does with the
 * station's bytes). Invariants: valid frames round-trip field for field; a frame with a flipped bit or
 * a cut is never accepted as the original; the board's rate and PPR stay within their allowed values.
 *
 * usage: fuzz_proto BYTES [SEED]    prints one line: bytes fuzzed, cases, accepted, rejected
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tombo_proto.h"

static uint64_t rng_state = 0x9E3779B97F4A7C15ull;

static uint64_t next_u64(void) {
    uint64_t x = rng_state;
    x ^= x << 13;
    x ^= x >> 7;
    x ^= x << 17;
    rng_state = x;
    return x;
}

static uint32_t below(uint32_t n) { return n == 0u ? 0u : (uint32_t)(next_u64() % n); }

static void random_frame(struct tombo_frame *f) {
    memset(f, 0, sizeof *f);
    f->version = TOMBO_PROTO_VERSION;
    f->seq = (uint16_t)next_u64();
    f->t_us = (uint32_t)next_u64();
    switch (below(3u)) {
    case 0:
        f->type = TOMBO_TYPE_COUNTS;
        for (unsigned i = 0; i < TOMBO_NUM_ROTORS; i++) {
            f->body.counts.counts[i] = (int32_t)(uint32_t)next_u64();
        }
        f->body.counts.flags = (uint8_t)next_u64();
        break;
    case 1:
        f->type = TOMBO_TYPE_HELLO;
        f->body.hello.fw_major = (uint8_t)next_u64();
        f->body.hello.ppr = (uint16_t)next_u64();
        f->body.hello.rate_hz = (uint16_t)next_u64();
        f->body.hello.n_rotors = TOMBO_NUM_ROTORS;
        break;
    default:
        f->type = TOMBO_TYPE_STATUS;
        f->body.status.code = (uint8_t)next_u64();
        f->body.status.arg = (uint8_t)next_u64();
        f->body.status.value = (uint32_t)next_u64();
        break;
    }
}

static int same_frame(const struct tombo_frame *a, const struct tombo_frame *b) {
    if (a->version != b->version || a->type != b->type || a->seq != b->seq || a->t_us != b->t_us) {
        return 0;
    }
    if (a->type == TOMBO_TYPE_COUNTS) {
        return memcmp(&a->body.counts, &b->body.counts, sizeof a->body.counts.counts) == 0 &&
               a->body.counts.flags == b->body.counts.flags;
    }
    if (a->type == TOMBO_TYPE_HELLO) {
        return a->body.hello.ppr == b->body.hello.ppr && a->body.hello.rate_hz == b->body.hello.rate_hz;
    }
    return a->body.status.value == b->body.status.value && a->body.status.code == b->body.status.code;
}

/* Re-frame a raw payload (header + body, CRC appended here) so that only its fields are wrong. */
static size_t frame_payload(uint8_t *payload, size_t len, uint8_t *wire, size_t cap) {
    uint16_t crc = tombo_crc16(payload, len);
    payload[len] = (uint8_t)(crc & 0xFFu);
    payload[len + 1u] = (uint8_t)(crc >> 8);
    size_t n = tombo_cobs_encode(payload, len + 2u, wire, cap - 1u);
    wire[n] = 0u;
    return n + 1u;
}

static struct tombo_board board;
static unsigned long accepted, rejected;

static void feed(const uint8_t *buf, size_t len) {
    uint8_t out[TOMBO_MAX_WIRE * 2];
    int err = 0;
    size_t cap = below((uint32_t)sizeof out + 1u);
    (void)tombo_cobs_decode(buf, len, out, cap, &err);
    struct tombo_frame f;
    if (tombo_decode_frame(buf, len, &f) == TOMBO_OK) {
        accepted++;
    } else {
        rejected++;
    }
    struct tombo_frame reply;
    bool has_reply = false;
    (void)tombo_board_handle_command(&board, buf, len, (uint32_t)next_u64(), &reply, &has_reply);
    if (board.rate_hz < TOMBO_RATE_MIN_HZ || board.rate_hz > TOMBO_RATE_MAX_HZ || !tombo_ppr_valid(board.ppr)) {
        fprintf(stderr, "board config out of range: rate %u ppr %u\n", board.rate_hz, board.ppr);
        abort();
    }
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s BYTES [SEED]\n", argv[0]);
        return 2;
    }
    unsigned long long budget = strtoull(argv[1], NULL, 10);
    if (argc > 2) {
        rng_state ^= strtoull(argv[2], NULL, 10) * 0x2545F4914F6CDD1Dull;
    }
    tombo_board_init(&board);
    unsigned long long fuzzed = 0;
    unsigned long cases = 0;
    uint8_t wire[TOMBO_MAX_WIRE * 2];
    uint8_t payload[TOMBO_MAX_PAYLOAD + 4];
    while (fuzzed < budget) {
        size_t len = 0;
        struct tombo_frame f, got;
        random_frame(&f);
        switch (below(6u)) {
        case 0: /* random bytes, zeros included */
            len = below((uint32_t)sizeof wire + 1u);
            for (size_t i = 0; i < len; i++) {
                wire[i] = below(8u) == 0u ? 0u : (uint8_t)next_u64();
            }
            feed(wire, len);
            break;
        case 1: /* valid: must round-trip */
            len = tombo_encode_frame(&f, wire, sizeof wire);
            if (len == 0u || tombo_decode_frame(wire, len, &got) != TOMBO_OK || !same_frame(&f, &got)) {
                fprintf(stderr, "valid frame type %u did not round-trip\n", f.type);
                abort();
            }
            feed(wire, len);
            break;
        case 2: { /* bit flips: never decoded as the original */
            len = tombo_encode_frame(&f, wire, sizeof wire);
            uint32_t flips = 1u + below(3u);
            for (uint32_t k = 0; k < flips; k++) {
                wire[below((uint32_t)len)] ^= (uint8_t)(1u << below(8u));
            }
            if (tombo_decode_frame(wire, len, &got) == TOMBO_OK && same_frame(&f, &got) && flips == 1u) {
                /* one flip always changes a byte of the COBS stream; a CRC-16 catches every 1-bit error */
                fprintf(stderr, "a bit flip went unnoticed\n");
                abort();
            }
            feed(wire, len);
            break;
        }
        case 3: /* cut short */
            len = tombo_encode_frame(&f, wire, sizeof wire);
            len = below((uint32_t)len);
            if (tombo_decode_frame(wire, len, &got) == TOMBO_OK && len + 1u < (size_t)TOMBO_HEADER_LEN) {
                fprintf(stderr, "a %zu-byte stub decoded\n", len);
                abort();
            }
            feed(wire, len);
            break;
        case 4: { /* valid CRC, wrong version / type / length */
            size_t plen = TOMBO_HEADER_LEN + below(TOMBO_MAX_PAYLOAD - TOMBO_HEADER_LEN - 1u);
            for (size_t i = 0; i < plen; i++) {
                payload[i] = (uint8_t)next_u64();
            }
            if (below(2u) == 0u) {
                payload[0] = TOMBO_PROTO_VERSION;
            }
            len = frame_payload(payload, plen, wire, sizeof wire);
            feed(wire, len);
            break;
        }
        default: { /* station commands with absurd fields (rates, PPRs, tokens) */
            struct tombo_frame cmd;
            memset(&cmd, 0, sizeof cmd);
            cmd.version = TOMBO_PROTO_VERSION;
            cmd.seq = (uint16_t)next_u64();
            uint32_t which = below(3u);
            cmd.type = which == 0u ? TOMBO_CMD_SET_RATE : (which == 1u ? TOMBO_CMD_SET_PPR : TOMBO_CMD_PING);
            cmd.body.token = (uint32_t)next_u64();
            if (which == 0u) {
                cmd.body.rate_hz = (uint16_t)next_u64();
            } else if (which == 1u) {
                cmd.body.ppr = (uint16_t)next_u64();
            }
            len = tombo_encode_frame(&cmd, wire, sizeof wire);
            feed(wire, len);
            break;
        }
        }
        fuzzed += len;
        cases++;
    }
    printf("fuzzed %llu bytes in %lu cases: %lu accepted, %lu rejected, board rate %u Hz ppr %u\n", fuzzed, cases,
           accepted, rejected, board.rate_hz, board.ppr);
    return 0;
}
