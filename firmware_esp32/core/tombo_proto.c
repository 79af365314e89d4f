/* Tombo encoder board wire format v1: see tombo_proto.h. Portable C11, no libc. */
#include "tombo_proto.h"

uint16_t tombo_crc16(const uint8_t *data, size_t len)
{
    uint16_t crc = 0xFFFFu;
    for (size_t i = 0; i < len; ++i) {
        crc = (uint16_t)(crc ^ (uint16_t)((uint16_t)data[i] << 8));
        for (int bit = 0; bit < 8; ++bit) {
            if (crc & 0x8000u) {
                crc = (uint16_t)((uint16_t)(crc << 1) ^ 0x1021u);
            } else {
                crc = (uint16_t)(crc << 1);
            }
        }
    }
    return crc;
}

size_t tombo_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap)
{
    size_t code_at = 0;
    size_t w = 1;
    uint8_t code = 1;
    if (out_cap < 1u) {
        return 0;
    }
    for (size_t i = 0; i < len; ++i) {
        if (in[i] == 0u) {
            out[code_at] = code;
            code_at = w++;
            code = 1;
            if (code_at >= out_cap) {
                return 0;
            }
        } else {
            if (w >= out_cap) {
                return 0;
            }
            out[w++] = in[i];
            ++code;
            if (code == 0xFFu) {
                out[code_at] = code;
                code_at = w++;
                code = 1;
                if (code_at >= out_cap && i + 1u < len) {
                    return 0;
                }
            }
        }
    }
    if (code_at >= out_cap) {
        return 0;
    }
    out[code_at] = code;
    return w;
}

size_t tombo_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap, int *err)
{
    size_t r = 0;
    size_t w = 0;
    *err = TOMBO_OK;
    while (r < len) {
        uint8_t code = in[r++];
        if (code == 0u) {
            *err = TOMBO_ERR_COBS;
            return 0;
        }
        for (uint8_t k = 1; k < code; ++k) {
            if (r >= len || in[r] == 0u) {
                *err = TOMBO_ERR_COBS;
                return 0;
            }
            if (w >= out_cap) {
                *err = TOMBO_ERR_BUFFER;
                return 0;
            }
            out[w++] = in[r++];
        }
        if (code != 0xFFu && r < len) {
            if (w >= out_cap) {
                *err = TOMBO_ERR_BUFFER;
                return 0;
            }
            out[w++] = 0u;
        }
    }
    return w;
}

int tombo_body_len(uint8_t type)
{
    switch (type) {
    case TOMBO_TYPE_COUNTS:
        return 4 * (int)TOMBO_NUM_ROTORS + 1;
    case TOMBO_TYPE_HELLO:
        return 8;
    case TOMBO_TYPE_STATUS:
        return 6;
    case TOMBO_CMD_SET_RATE:
    case TOMBO_CMD_SET_PPR:
        return 2;
    case TOMBO_CMD_PING:
        return 4;
    case TOMBO_CMD_HELLO:
        return 0;
    case TOMBO_TYPE_INDEX:
        return 4 * (int)TOMBO_NUM_ROTORS + 1;
    case TOMBO_CMD_INDEX_ENABLE:
        return 1;
    default:
        return -1;
    }
}

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

static uint16_t get_u16(const uint8_t *p)
{
    return (uint16_t)((uint16_t)p[0] | (uint16_t)((uint16_t)p[1] << 8));
}

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* Two's complement conversion without implementation-defined casts. */
static uint32_t i32_to_u32(int32_t v)
{
    return (uint32_t)v;
}

static int32_t u32_to_i32(uint32_t v)
{
    if (v <= 0x7FFFFFFFu) {
        return (int32_t)v;
    }
    return (int32_t)(v - 0x80000000u) - (int32_t)0x7FFFFFFF - 1;
}

/* The body of counts and index frames: one i32 per rotor, then a u8 (flags, or the valid mask). */
static size_t put_rotors(uint8_t *p, const int32_t v[TOMBO_NUM_ROTORS], uint8_t tail)
{
    for (unsigned i = 0; i < TOMBO_NUM_ROTORS; ++i) {
        put_u32(p + 4u * i, i32_to_u32(v[i]));
    }
    p[4u * TOMBO_NUM_ROTORS] = tail;
    return 4u * TOMBO_NUM_ROTORS + 1u;
}

static uint8_t get_rotors(const uint8_t *b, int32_t v[TOMBO_NUM_ROTORS])
{
    for (unsigned i = 0; i < TOMBO_NUM_ROTORS; ++i) {
        v[i] = u32_to_i32(get_u32(b + 4u * i));
    }
    return b[4u * TOMBO_NUM_ROTORS];
}

static size_t pack_payload(const struct tombo_frame *f, uint8_t *p)
{
    size_t n = TOMBO_HEADER_LEN;
    p[0] = f->version;
    p[1] = f->type;
    put_u16(p + 2, f->seq);
    put_u32(p + 4, f->t_us);
    switch (f->type) {
    case TOMBO_TYPE_COUNTS:
        n += put_rotors(p + n, f->body.counts.counts, f->body.counts.flags);
        break;
    case TOMBO_TYPE_HELLO:
        p[n++] = f->body.hello.fw_major;
        p[n++] = f->body.hello.fw_minor;
        put_u16(p + n, f->body.hello.ppr);
        n += 2u;
        put_u16(p + n, f->body.hello.rate_hz);
        n += 2u;
        p[n++] = f->body.hello.n_rotors;
        p[n++] = f->body.hello.flags;
        break;
    case TOMBO_TYPE_STATUS:
        p[n++] = f->body.status.code;
        p[n++] = f->body.status.arg;
        put_u32(p + n, f->body.status.value);
        n += 4u;
        break;
    case TOMBO_CMD_SET_RATE:
        put_u16(p + n, f->body.rate_hz);
        n += 2u;
        break;
    case TOMBO_CMD_SET_PPR:
        put_u16(p + n, f->body.ppr);
        n += 2u;
        break;
    case TOMBO_CMD_PING:
        put_u32(p + n, f->body.token);
        n += 4u;
        break;
    case TOMBO_CMD_HELLO:
        break;
    case TOMBO_TYPE_INDEX:
        n += put_rotors(p + n, f->body.index.latched, f->body.index.valid);
        break;
    case TOMBO_CMD_INDEX_ENABLE:
        p[n++] = f->body.index_on;
        break;
    default:
        return 0;
    }
    return n;
}

size_t tombo_encode_frame(const struct tombo_frame *frame, uint8_t *out, size_t out_cap)
{
    uint8_t payload[TOMBO_MAX_PAYLOAD];
    size_t n = pack_payload(frame, payload);
    if (n == 0u) {
        return 0;
    }
    uint16_t crc = tombo_crc16(payload, n);
    put_u16(payload + n, crc);
    n += TOMBO_CRC_LEN;
    if (out_cap < 1u) {
        return 0;
    }
    size_t w = tombo_cobs_encode(payload, n, out, out_cap - 1u);
    if (w == 0u) {
        return 0;
    }
    out[w++] = 0u;
    return w;
}

int tombo_decode_frame(const uint8_t *wire, size_t len, struct tombo_frame *frame)
{
    uint8_t p[TOMBO_MAX_PAYLOAD];
    struct tombo_frame f;
    int err = TOMBO_OK;
    if (len > 0u && wire[len - 1u] == 0u) {
        --len;
    }
    if (len == 0u) {
        return TOMBO_ERR_COBS;
    }
    size_t n = tombo_cobs_decode(wire, len, p, sizeof p, &err);
    if (err == TOMBO_ERR_BUFFER) {
        return TOMBO_ERR_LENGTH;
    }
    if (err != TOMBO_OK) {
        return err;
    }
    if (n < TOMBO_HEADER_LEN + TOMBO_CRC_LEN) {
        return TOMBO_ERR_LENGTH;
    }
    if (tombo_crc16(p, n - TOMBO_CRC_LEN) != get_u16(p + n - TOMBO_CRC_LEN)) {
        return TOMBO_ERR_CRC;
    }
    if (p[0] != TOMBO_PROTO_VERSION) {
        return TOMBO_ERR_VERSION;
    }
    int body = tombo_body_len(p[1]);
    if (body < 0) {
        return TOMBO_ERR_TYPE;
    }
    if (n != TOMBO_HEADER_LEN + (size_t)body + TOMBO_CRC_LEN) {
        return TOMBO_ERR_LENGTH;
    }
    f.version = p[0];
    f.type = p[1];
    f.seq = get_u16(p + 2);
    f.t_us = get_u32(p + 4);
    const uint8_t *b = p + TOMBO_HEADER_LEN;
    switch (f.type) {
    case TOMBO_TYPE_COUNTS:
        f.body.counts.flags = get_rotors(b, f.body.counts.counts);
        break;
    case TOMBO_TYPE_HELLO:
        f.body.hello.fw_major = b[0];
        f.body.hello.fw_minor = b[1];
        f.body.hello.ppr = get_u16(b + 2);
        f.body.hello.rate_hz = get_u16(b + 4);
        f.body.hello.n_rotors = b[6];
        f.body.hello.flags = b[7];
        break;
    case TOMBO_TYPE_STATUS:
        f.body.status.code = b[0];
        f.body.status.arg = b[1];
        f.body.status.value = get_u32(b + 2);
        break;
    case TOMBO_CMD_SET_RATE:
        f.body.rate_hz = get_u16(b);
        break;
    case TOMBO_CMD_SET_PPR:
        f.body.ppr = get_u16(b);
        break;
    case TOMBO_CMD_PING:
        f.body.token = get_u32(b);
        break;
    case TOMBO_TYPE_INDEX:
        f.body.index.valid = get_rotors(b, f.body.index.latched);
        break;
    case TOMBO_CMD_INDEX_ENABLE:
        f.body.index_on = b[0];
        break;
    default: /* TOMBO_CMD_HELLO has no body */
        break;
    }
    *frame = f;
    return TOMBO_OK;
}

bool tombo_ppr_valid(uint16_t ppr)
{
    static const uint16_t table[] = {48, 96, 100, 125, 192, 200, 250, 256,
                                     384, 400, 500, 512, 800, 1000, 1024, 2048};
    for (size_t i = 0; i < sizeof table / sizeof table[0]; ++i) {
        if (table[i] == ppr) {
            return true;
        }
    }
    return false;
}

void tombo_accum_init(struct tombo_accum *acc, int16_t raw)
{
    acc->total = 0u;
    acc->last_raw = raw;
}

int32_t tombo_accum_sample(struct tombo_accum *acc, int16_t raw)
{
    /* Difference modulo 2^16, reinterpreted as signed: the short way round. */
    uint16_t diff = (uint16_t)((uint16_t)raw - (uint16_t)acc->last_raw);
    int32_t delta = diff <= 0x7FFFu ? (int32_t)diff : (int32_t)diff - 65536;
    acc->total += (uint32_t)delta;
    acc->last_raw = raw;
    return u32_to_i32(acc->total);
}

void tombo_accum_overflow(struct tombo_accum *acc, int32_t limit)
{
    /* The counter ran from last_raw to +-limit and restarted at 0: add that run. */
    acc->total += (uint32_t)(limit - (int32_t)acc->last_raw);
    acc->last_raw = 0;
}

void tombo_counter_init(struct tombo_counter *c, int32_t limit, int32_t raw, int32_t resets_total)
{
    c->total = 0u;
    c->last_raw = raw;
    c->resets_seen = resets_total;
    c->credit = 0;
    c->limit = limit;
}

int32_t tombo_counter_read(struct tombo_counter *c, int32_t raw, int32_t resets_total)
{
    int32_t reported = resets_total - c->resets_seen;
    c->resets_seen = resets_total;
    if (c->credit != 0 && reported != 0) {
        /* The interrupt of a reset already counted has run: it is not new. */
        int32_t used = reported > 0 ? (c->credit > 0 ? 1 : 0) : (c->credit < 0 ? -1 : 0);
        reported -= used;
        c->credit -= used;
    }
    int32_t delta = raw - c->last_raw + reported * c->limit;
    int32_t half = c->limit / 2;
    if (delta < -half) {
        delta += c->limit; /* counted up through +limit, reset to 0, interrupt pending */
        c->credit += 1;
    } else if (delta > half) {
        delta -= c->limit; /* counted down through -limit */
        c->credit -= 1;
    }
    c->total += (uint32_t)delta;
    c->last_raw = raw;
    return u32_to_i32(c->total);
}

int32_t tombo_counter_peek(const struct tombo_counter *c, int32_t raw, int32_t resets_total)
{
    struct tombo_counter copy = *c;
    return tombo_counter_read(&copy, raw, resets_total);
}

void tombo_index_take(struct tombo_index *index, unsigned rotor, const struct tombo_counter *c,
                      const struct tombo_latch *latch)
{
    if (rotor >= TOMBO_NUM_ROTORS || !latch->pending) {
        return;
    }
    index->latched[rotor] = tombo_counter_peek(c, latch->raw, latch->resets_total);
    index->valid = (uint8_t)(index->valid | (1u << rotor));
}

uint16_t tombo_reads_per_frame(uint16_t rate_hz)
{
    if (rate_hz == 0u || rate_hz >= TOMBO_MIN_READ_HZ) {
        return 1u;
    }
    return (uint16_t)((TOMBO_MIN_READ_HZ + rate_hz - 1u) / rate_hz);
}

uint32_t tombo_glitch_ns(uint16_t ppr, uint32_t max_rpm)
{
    if (ppr == 0u || max_rpm == 0u) {
        return TOMBO_GLITCH_MAX_NS;
    }
    uint64_t level_ns = 60000000000ull / ((uint64_t)max_rpm * ppr * 2ull);
    uint64_t ns = level_ns / 2ull;
    return ns > TOMBO_GLITCH_MAX_NS ? TOMBO_GLITCH_MAX_NS : (uint32_t)ns;
}

uint16_t tombo_max_rate_hz(uint32_t baud)
{
    uint32_t hz = baud / (10u * TOMBO_COUNTS_WIRE_MAX);
    if (hz > TOMBO_RATE_MAX_HZ) {
        hz = TOMBO_RATE_MAX_HZ;
    }
    return (uint16_t)hz;
}

void tombo_board_init(struct tombo_board *board)
{
    board->rate_hz = TOMBO_DEFAULT_RATE_HZ;
    board->max_rate_hz = TOMBO_RATE_MAX_HZ;
    board->ppr = TOMBO_DEFAULT_PPR;
    board->tx_seq = 0u;
    board->config_changed = false;
    board->hello_requested = true; /* a hello goes out at boot */
    board->index_wired = false;
    board->index_enabled = false;
}

static void board_header(struct tombo_board *board, uint8_t type, uint32_t t_us, struct tombo_frame *out)
{
    out->version = TOMBO_PROTO_VERSION;
    out->type = type;
    out->seq = board->tx_seq;
    out->t_us = t_us;
    board->tx_seq = (uint16_t)(board->tx_seq + 1u);
}

static void status_reply(struct tombo_board *board, uint32_t t_us, uint8_t code, uint8_t arg, uint32_t value,
                         struct tombo_frame *reply)
{
    board_header(board, TOMBO_TYPE_STATUS, t_us, reply);
    reply->body.status.code = code;
    reply->body.status.arg = arg;
    reply->body.status.value = value;
}

void tombo_board_status_frame(struct tombo_board *board, uint32_t t_us, uint8_t code, uint8_t arg, uint32_t value,
                              struct tombo_frame *out)
{
    status_reply(board, t_us, code, arg, value, out);
}

int tombo_board_handle_command(struct tombo_board *board, const uint8_t *wire, size_t len,
                               uint32_t now_us, struct tombo_frame *reply, bool *has_reply)
{
    struct tombo_frame cmd;
    *has_reply = false;
    int err = tombo_decode_frame(wire, len, &cmd);
    if (err != TOMBO_OK) {
        return err; /* undecodable: no side effect, nothing to answer */
    }
    switch (cmd.type) {
    case TOMBO_CMD_SET_RATE:
        if (cmd.body.rate_hz < TOMBO_RATE_MIN_HZ || cmd.body.rate_hz > TOMBO_RATE_MAX_HZ) {
            status_reply(board, now_us, TOMBO_STATUS_NACK, cmd.type, TOMBO_ERR_RANGE, reply);
            *has_reply = true;
            return TOMBO_ERR_RANGE;
        }
        if (cmd.body.rate_hz > board->max_rate_hz) {
            /* More frames than the UART carries: they would queue and be dropped. */
            status_reply(board, now_us, TOMBO_STATUS_NACK, cmd.type, TOMBO_ERR_BAUD, reply);
            *has_reply = true;
            return TOMBO_ERR_BAUD;
        }
        board->config_changed = board->config_changed || board->rate_hz != cmd.body.rate_hz;
        board->rate_hz = cmd.body.rate_hz;
        break;
    case TOMBO_CMD_SET_PPR:
        if (!tombo_ppr_valid(cmd.body.ppr)) {
            status_reply(board, now_us, TOMBO_STATUS_NACK, cmd.type, TOMBO_ERR_RANGE, reply);
            *has_reply = true;
            return TOMBO_ERR_RANGE;
        }
        board->config_changed = board->config_changed || board->ppr != cmd.body.ppr;
        board->ppr = cmd.body.ppr;
        break;
    case TOMBO_CMD_PING:
        status_reply(board, now_us, TOMBO_STATUS_PONG, cmd.type, cmd.body.token, reply);
        *has_reply = true;
        return TOMBO_OK;
    case TOMBO_CMD_HELLO:
        tombo_board_hello_frame(board, now_us, reply);
        *has_reply = true;
        return TOMBO_OK;
    case TOMBO_CMD_INDEX_ENABLE:
        if (cmd.body.index_on > 1u) {
            status_reply(board, now_us, TOMBO_STATUS_NACK, cmd.type, TOMBO_ERR_RANGE, reply);
            *has_reply = true;
            return TOMBO_ERR_RANGE;
        }
        if (cmd.body.index_on && !board->index_wired) {
            /* No index channels on this board: the station keeps to the counts (the hub rule). */
            status_reply(board, now_us, TOMBO_STATUS_NACK, cmd.type, TOMBO_ERR_TYPE, reply);
            *has_reply = true;
            return TOMBO_ERR_TYPE;
        }
        board->index_enabled = cmd.body.index_on != 0u;
        break;
    default:
        /* A board frame sent to the board: decodable but not a command. */
        status_reply(board, now_us, TOMBO_STATUS_NACK, cmd.type, TOMBO_ERR_TYPE, reply);
        *has_reply = true;
        return TOMBO_ERR_TYPE;
    }
    status_reply(board, now_us, TOMBO_STATUS_ACK, cmd.type, 0u, reply);
    *has_reply = true;
    return TOMBO_OK;
}

void tombo_board_counts_frame(struct tombo_board *board, uint32_t t_us,
                              const int32_t counts[TOMBO_NUM_ROTORS], uint8_t flags,
                              struct tombo_frame *out)
{
    board_header(board, TOMBO_TYPE_COUNTS, t_us, out);
    for (unsigned i = 0; i < TOMBO_NUM_ROTORS; ++i) {
        out->body.counts.counts[i] = counts[i];
    }
    if (board->config_changed) {
        flags = (uint8_t)(flags | TOMBO_FLAG_CONFIG_CHANGED);
        board->config_changed = false;
    }
    out->body.counts.flags = flags;
}

void tombo_board_hello_frame(struct tombo_board *board, uint32_t t_us, struct tombo_frame *out)
{
    board_header(board, TOMBO_TYPE_HELLO, t_us, out);
    out->body.hello.fw_major = TOMBO_FW_MAJOR;
    out->body.hello.fw_minor = TOMBO_FW_MINOR;
    out->body.hello.ppr = board->ppr;
    out->body.hello.rate_hz = board->rate_hz;
    out->body.hello.n_rotors = TOMBO_NUM_ROTORS;
    out->body.hello.flags = (uint8_t)(TOMBO_HELLO_X4 | (board->index_wired ? TOMBO_HELLO_INDEX : 0u));
    board->hello_requested = false;
}

void tombo_board_index_frame(struct tombo_board *board, uint32_t t_us, const struct tombo_index *index,
                             struct tombo_frame *out)
{
    board_header(board, TOMBO_TYPE_INDEX, t_us, out);
    out->body.index = *index;
}
