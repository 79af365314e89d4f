/*
 * Tombo encoder board wire format, version 1 (see DESIGN.md, "Encoder wire format").
 *
 * Portable C11: only <stdint.h>, <stddef.h> and <stdbool.h>, no libc calls, no
 * ESP-IDF headers, so the same file builds for the ESP32, for a 32-bit
 * freestanding target, and on the host where the unit tests run.
 *
 * Every frame is: header (version u8, type u8, seq u16, t_us u32), a body that
 * depends on the type, and a CRC-16/CCITT-FALSE (u16) over header and body.
 * All multi-byte fields are little-endian. The whole payload is COBS-encoded
 * and followed by one 0x00 delimiter, so a reader resynchronises on the next
 * zero after any garbage.
 */
#ifndef TOMBO_PROTO_H
#define TOMBO_PROTO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define TOMBO_PROTO_VERSION 1u
#define TOMBO_NUM_ROTORS 4u

/* Frame types. Board -> station below 0x10, station -> board from 0x10. */
enum tombo_frame_type {
    TOMBO_TYPE_COUNTS = 1,
    TOMBO_TYPE_HELLO = 2,
    TOMBO_TYPE_STATUS = 3,
    TOMBO_TYPE_INDEX = 4, /* extension of v1: counts latched at the index pulses, only once asked for */
    TOMBO_CMD_SET_RATE = 0x10,
    TOMBO_CMD_SET_PPR = 0x11,
    TOMBO_CMD_PING = 0x12,
    TOMBO_CMD_HELLO = 0x13,
    TOMBO_CMD_INDEX_ENABLE = 0x14
};

/* Hello flags. */
#define TOMBO_HELLO_X4 ((uint8_t)0x01u)    /* x4 quadrature decoding */
#define TOMBO_HELLO_INDEX ((uint8_t)0x02u) /* the encoders' index channels are wired: INDEX can be asked for */

/* Per-rotor error bits 0..3, then frame-wide bits (counts.flags). */
#define TOMBO_FLAG_ROTOR_ERROR(i) ((uint8_t)(1u << (i)))
#define TOMBO_FLAG_OVERFLOW ((uint8_t)0x10u)       /* a hardware counter overflowed and was accumulated */
#define TOMBO_FLAG_CONFIG_CHANGED ((uint8_t)0x20u) /* rate or PPR changed since the previous frame */
#define TOMBO_FLAG_SAMPLE_LATE ((uint8_t)0x40u)    /* the sample timer fired late (missed deadline) */

/* Status codes (status.code). */
enum tombo_status_code {
    TOMBO_STATUS_OK = 0,
    TOMBO_STATUS_PONG = 1,        /* value = the ping token */
    TOMBO_STATUS_ACK = 2,         /* arg = command type accepted */
    TOMBO_STATUS_NACK = 3,        /* arg = command type refused, value = tombo_error */
    TOMBO_STATUS_ENCODER_FAULT = 4, /* arg = rotor index */
    TOMBO_STATUS_TX_OVERRUN = 5   /* value = frames dropped because the UART was busy */
};

/* Errors returned by the decoder and the command handler. */
enum tombo_error {
    TOMBO_OK = 0,
    TOMBO_ERR_COBS = 1,      /* malformed COBS block */
    TOMBO_ERR_LENGTH = 2,    /* payload length does not match the type */
    TOMBO_ERR_CRC = 3,       /* CRC mismatch */
    TOMBO_ERR_VERSION = 4,   /* unknown protocol version */
    TOMBO_ERR_TYPE = 5,      /* unknown frame type */
    TOMBO_ERR_RANGE = 6,     /* a field is out of its allowed range */
    TOMBO_ERR_BUFFER = 7,    /* output buffer too small */
    TOMBO_ERR_BAUD = 8       /* the rate asked for needs more than the UART's baud rate carries */
};

#define TOMBO_HEADER_LEN 8u
#define TOMBO_CRC_LEN 2u
#define TOMBO_MAX_PAYLOAD 64u
/* COBS adds at most one byte per 254 plus one; plus the delimiter. */
#define TOMBO_MAX_WIRE (TOMBO_MAX_PAYLOAD + TOMBO_MAX_PAYLOAD / 254u + 2u)

#define TOMBO_RATE_MIN_HZ 1u
#define TOMBO_RATE_MAX_HZ 5000u
#define TOMBO_DEFAULT_RATE_HZ 50u
#define TOMBO_DEFAULT_PPR 2048u

struct tombo_counts {
    int32_t counts[TOMBO_NUM_ROTORS]; /* cumulative quadrature counts, wrap modulo 2^32 */
    uint8_t flags;
};

/* Per rotor, the cumulative count (the counts frame's counter) at its encoder's last index pulse;
 * valid bit i once rotor i's index has been seen. */
struct tombo_index {
    int32_t latched[TOMBO_NUM_ROTORS];
    uint8_t valid;
};

struct tombo_hello {
    uint8_t fw_major;
    uint8_t fw_minor;
    uint16_t ppr;      /* pulses per revolution per channel; counts/rev = 4 * ppr */
    uint16_t rate_hz;  /* sample rate of counts frames */
    uint8_t n_rotors;
    uint8_t flags;
};

struct tombo_status {
    uint8_t code;  /* enum tombo_status_code */
    uint8_t arg;
    uint32_t value;
};

struct tombo_frame {
    uint8_t version;
    uint8_t type;
    uint16_t seq;
    uint32_t t_us;
    union {
        struct tombo_counts counts;
        struct tombo_hello hello;
        struct tombo_status status;
        uint16_t rate_hz; /* TOMBO_CMD_SET_RATE */
        uint16_t ppr;     /* TOMBO_CMD_SET_PPR */
        uint32_t token;   /* TOMBO_CMD_PING */
        struct tombo_index index;
        uint8_t index_on; /* TOMBO_CMD_INDEX_ENABLE: 1 on, 0 off */
    } body;
};

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor. */
uint16_t tombo_crc16(const uint8_t *data, size_t len);

/* COBS without the trailing delimiter. Return bytes written, or 0 on error. */
size_t tombo_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap);
size_t tombo_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap, int *err);

/* Body length for a frame type, or -1 if the type is unknown. */
int tombo_body_len(uint8_t type);

/* Serialise a frame to wire bytes (COBS + trailing 0x00). Returns bytes written, 0 on error. */
size_t tombo_encode_frame(const struct tombo_frame *frame, uint8_t *out, size_t out_cap);

/*
 * Parse one wire frame: COBS bytes with or without the trailing zero.
 * Returns TOMBO_OK and fills *frame, or an error and leaves *frame untouched.
 */
int tombo_decode_frame(const uint8_t *wire, size_t len, struct tombo_frame *frame);

/* True if ppr is one of the AMT10E3 DIP-switch settings. */
bool tombo_ppr_valid(uint16_t ppr);

/*
 * Accumulate a 16-bit signed hardware counter into a 32-bit count that wraps
 * modulo 2^32. Correct as long as the counter moves less than 32768 counts
 * between two samples; faster counters must also report overflow through
 * tombo_accum_overflow() from the watch-point interrupt.
 */
struct tombo_accum {
    uint32_t total;   /* unsigned so that wrap-around is defined behaviour */
    int16_t last_raw;
};

void tombo_accum_init(struct tombo_accum *acc, int16_t raw);
/* raw is the counter value now; returns the new cumulative count. */
int32_t tombo_accum_sample(struct tombo_accum *acc, int16_t raw);
/* The hardware counter hit limit (+limit or -limit) and was reset to 0. */
void tombo_accum_overflow(struct tombo_accum *acc, int32_t limit);

/*
 * The race-free read of a PCNT unit that resets to 0 at +-limit. The overflow
 * ISR only counts the resets it saw (resets_total: +1 at +limit, -1 at
 * -limit); the sampler reads the hardware counter and resets_total in one
 * critical section and hands both here. A reset the hardware made but whose
 * interrupt has not run yet (masked by that critical section) shows as a jump
 * of more than limit/2; it is counted at once and not again when the ISR
 * reports it. Correct while a rotor moves less than limit/2 counts between
 * two samples. (The older tombo_accum_sample/_overflow pair needed the ISR to
 * run exactly between two reads: an overflow between the read and the
 * accumulation counted a whole limit twice.)
 */
struct tombo_counter {
    uint32_t total;       /* unsigned so that wrap-around is defined behaviour */
    int32_t last_raw;
    int32_t resets_seen;  /* resets_total at the last read */
    int32_t credit;       /* resets counted ahead of their interrupt */
    int32_t limit;
};

void tombo_counter_init(struct tombo_counter *c, int32_t limit, int32_t raw, int32_t resets_total);
int32_t tombo_counter_read(struct tombo_counter *c, int32_t raw, int32_t resets_total);
/* The cumulative count a reading taken since the last tombo_counter_read stands for, without counting it:
 * for a reading latched by another interrupt (the index pulse) between two reads. */
int32_t tombo_counter_peek(const struct tombo_counter *c, int32_t raw, int32_t resets_total);

/*
 * The index pulse's latch. The index GPIO interrupt (the same priority as the PCNT overflow interrupt, so
 * neither runs inside the other) stores the hardware counter and the resets it has seen and sets pending;
 * the sampler, inside the critical section where it reads the counter, copies the latch and clears
 * pending, then converts it with tombo_index_take *before* tombo_counter_read of the same sample, so the
 * latch always lies between the counter's previous read and this one.
 */
struct tombo_latch {
    int32_t raw;
    int32_t resets_total;
    bool pending;
};

void tombo_index_take(struct tombo_index *index, unsigned rotor, const struct tombo_counter *c,
                      const struct tombo_latch *latch);

/*
 * The counters are read at least TOMBO_MIN_READ_HZ whatever the frame rate, so
 * that a rotor moves less than limit/2 between two reads (at 200 Hz: 5120
 * counts at 7500 rpm, 2048 PPR x4, against 15000); a frame goes out every
 * tombo_reads_per_frame() reads.
 */
#define TOMBO_MIN_READ_HZ 200u
uint16_t tombo_reads_per_frame(uint16_t rate_hz);

/* PCNT's glitch filter takes at most 1023 APB cycles (80 MHz): 12787 ns. */
#define TOMBO_GLITCH_MAX_NS 12787u
/*
 * Glitch filter width for ppr at max_rpm: half of the shortest level of a
 * channel (60e9 / (rpm * ppr * 2) ns), clamped to what the hardware takes.
 */
uint32_t tombo_glitch_ns(uint16_t ppr, uint32_t max_rpm);

/* The longest counts frame on the wire (COBS worst case + delimiter), and the
 * highest rate a UART at baud carries with 8N1 (10 bits a byte). */
#define TOMBO_COUNTS_WIRE_MAX 30u
uint16_t tombo_max_rate_hz(uint32_t baud);

/* Board configuration that station commands change. */
struct tombo_board {
    uint16_t rate_hz;
    uint16_t ppr;
    uint16_t tx_seq;
    uint16_t max_rate_hz; /* from the UART baud rate: SET_RATE above it is refused (TOMBO_ERR_BAUD) */
    bool config_changed;
    bool hello_requested;
    bool index_wired;   /* the encoders' index channels are connected (board_config.h) */
    bool index_enabled; /* the station asked for INDEX frames */
};

void tombo_board_init(struct tombo_board *board);

/*
 * Handle one wire frame received from the station. On success the board
 * config may change and *reply holds the frame to send back (ack, pong or
 * hello). A bad frame leaves the board untouched and produces a NACK reply
 * when the frame could at least be decoded. Returns TOMBO_OK or an error.
 */
int tombo_board_handle_command(struct tombo_board *board, const uint8_t *wire, size_t len,
                               uint32_t now_us, struct tombo_frame *reply, bool *has_reply);

/* Fill a counts/hello frame with the next sequence number. */
void tombo_board_counts_frame(struct tombo_board *board, uint32_t t_us,
                              const int32_t counts[TOMBO_NUM_ROTORS], uint8_t flags,
                              struct tombo_frame *out);
void tombo_board_hello_frame(struct tombo_board *board, uint32_t t_us, struct tombo_frame *out);
/* An index frame (sent after the counts frame of the same sample, while index_enabled). */
void tombo_board_index_frame(struct tombo_board *board, uint32_t t_us, const struct tombo_index *index,
                             struct tombo_frame *out);
/* A status frame (e.g. TOMBO_STATUS_TX_OVERRUN with the number of frames dropped). */
void tombo_board_status_frame(struct tombo_board *board, uint32_t t_us, uint8_t code, uint8_t arg, uint32_t value,
                              struct tombo_frame *out);

#define TOMBO_FW_MAJOR 1u
#define TOMBO_FW_MINOR 0u

#ifdef __cplusplus
}
#endif

#endif /* TOMBO_PROTO_H */
