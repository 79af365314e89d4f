/*
 * Software-in-the-loop board: the firmware core on simulated hardware counters.
 *
 * stdin, one command per line:
 *   t_us raw1 raw2 raw3 raw4     16-bit hardware counter readings at board time t_us
 *   ovf ROTOR LIMIT              the counter of ROTOR (0..3) hit LIMIT and was cleared
 *   limit L                      from now on the counters are PCNT units that reset to 0 at +-L,
 *                                read as the board reads them (tombo_counter_read)
 *   isr ROTOR STEP               the overflow interrupt of ROTOR ran: STEP +1 (high limit) or -1
 *   cmd HEX                      a station->board wire frame (COBS bytes in hex)
 * stdout: the wire frames the board would send (binary), starting with a hello.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tombo_proto.h"

static void emit(const struct tombo_frame *f)
{
    uint8_t wire[TOMBO_MAX_WIRE];
    size_t n = tombo_encode_frame(f, wire, sizeof wire);
    fwrite(wire, 1, n, stdout);
}

static size_t parse_hex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    unsigned v = 0;
    while (n < cap && sscanf(s, "%2x", &v) == 1) {
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

int main(void)
{
    struct tombo_board board;
    struct tombo_accum acc[TOMBO_NUM_ROTORS];
    struct tombo_counter pcnt[TOMBO_NUM_ROTORS];
    int32_t resets[TOMBO_NUM_ROTORS] = {0, 0, 0, 0};
    long limit = 0; /* 0: free-running 16-bit counters (tombo_accum) */
    struct tombo_frame f;
    char line[512];
    bool started = false;
    uint32_t last_t = 0;
    tombo_board_init(&board);
    tombo_board_hello_frame(&board, 0u, &f);
    emit(&f);
    while (fgets(line, sizeof line, stdin) != NULL) {
        if (strncmp(line, "cmd ", 4) == 0) {
            uint8_t wire[TOMBO_MAX_WIRE];
            size_t n = parse_hex(line + 4, wire, sizeof wire);
            bool has_reply = false;
            (void)tombo_board_handle_command(&board, wire, n, last_t, &f, &has_reply);
            if (has_reply) {
                emit(&f);
            }
            continue;
        }
        if (strncmp(line, "ovf ", 4) == 0) {
            int rotor = 0;
            long limit = 0;
            if (sscanf(line + 4, "%d %ld", &rotor, &limit) == 2 && rotor >= 0 && rotor < 4) {
                tombo_accum_overflow(&acc[rotor], (int32_t)limit);
            }
            continue;
        }
        if (strncmp(line, "limit ", 6) == 0) {
            limit = strtol(line + 6, NULL, 10);
            started = false;
            continue;
        }
        if (strncmp(line, "isr ", 4) == 0) {
            int rotor = 0;
            long step = 0;
            if (sscanf(line + 4, "%d %ld", &rotor, &step) == 2 && rotor >= 0 && rotor < 4) {
                resets[rotor] += (int32_t)step;
            }
            continue;
        }
        unsigned long t = 0;
        long raw[4];
        if (sscanf(line, "%lu %ld %ld %ld %ld", &t, &raw[0], &raw[1], &raw[2], &raw[3]) != 5) {
            fprintf(stderr, "sil: ignoring line: %s", line);
            continue;
        }
        int32_t counts[TOMBO_NUM_ROTORS];
        for (unsigned i = 0; i < TOMBO_NUM_ROTORS; ++i) {
            if (limit > 0) {
                if (!started) {
                    tombo_counter_init(&pcnt[i], (int32_t)limit, (int32_t)raw[i], resets[i]);
                }
                counts[i] = tombo_counter_read(&pcnt[i], (int32_t)raw[i], resets[i]);
                continue;
            }
            int16_t r = (int16_t)raw[i];
            if (!started) {
                tombo_accum_init(&acc[i], r);
            }
            counts[i] = tombo_accum_sample(&acc[i], r);
        }
        started = true;
        last_t = (uint32_t)t;
        tombo_board_counts_frame(&board, last_t, counts, 0u, &f);
        emit(&f);
    }
    fflush(stdout);
    return 0;
}
