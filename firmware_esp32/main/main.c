/*
 * ESP-IDF glue of the Tombo encoder board: four PCNT units in x4 quadrature,
 * a periodic esp_timer that samples them, the encoders' index pulses on GPIO
 * interrupts (when wired), and the UART to the ground station.
 * All framing, CRC, accumulation and command parsing is in core/ (host-tested).
 */
#include <string.h>

#include "board_config.h"
#include "driver/gpio.h"
#include "driver/pulse_cnt.h"
#include "driver/uart.h"
#include "esp_attr.h"
#include "esp_log.h"
#include "esp_timer.h"
#include "freertos/FreeRTOS.h"
#include "freertos/queue.h"
#include "freertos/task.h"
#include "tombo_proto.h"

static const char *TAG = "tombo";

static pcnt_unit_handle_t s_units[TOMBO_NUM_ROTORS];
static struct tombo_counter s_counter[TOMBO_NUM_ROTORS];
/* Resets each counter made at its limits, as the overflow interrupt saw them (+1 high, -1 low). */
static volatile int32_t s_resets[TOMBO_NUM_ROTORS];
static portMUX_TYPE s_count_lock = portMUX_INITIALIZER_UNLOCKED;
static struct tombo_board s_board;
static portMUX_TYPE s_board_lock = portMUX_INITIALIZER_UNLOCKED;
static esp_timer_handle_t s_sample_timer;
static QueueHandle_t s_tx_queue;
static volatile uint8_t s_pending_flags;
static int64_t s_next_deadline_us;
static uint16_t s_read_index; /* reads since the last frame */
static volatile uint32_t s_tx_dropped; /* frames the full TX queue refused since the last TX_OVERRUN */
/* The index pulses' latches (written by on_index under s_count_lock) and the counts they stand for. */
static struct tombo_latch s_latch[TOMBO_NUM_ROTORS];
static struct tombo_index s_index;

typedef struct {
    uint8_t len;
    uint8_t bytes[TOMBO_MAX_WIRE];
} wire_msg_t;

static bool IRAM_ATTR on_watch_point(pcnt_unit_handle_t unit, const pcnt_watch_event_data_t *ev, void *ctx)
{
    (void)unit;
    int rotor = (int)(intptr_t)ctx;
    portENTER_CRITICAL_ISR(&s_count_lock);
    s_resets[rotor] += ev->watch_point_value > 0 ? 1 : -1;
    portEXIT_CRITICAL_ISR(&s_count_lock);
    s_pending_flags |= TOMBO_FLAG_OVERFLOW;
    return false;
}

/* The index pulse: latch the hardware counter and the resets seen so far, together (the overflow
 * interrupt takes the same lock); the sampler converts the latch at its next read. */
static void IRAM_ATTR on_index(void *ctx)
{
    int rotor = (int)(intptr_t)ctx;
    int raw = 0;
    portENTER_CRITICAL_ISR(&s_count_lock);
    if (pcnt_unit_get_count(s_units[rotor], &raw) == ESP_OK) {
        s_latch[rotor].raw = raw;
        s_latch[rotor].resets_total = s_resets[rotor];
        s_latch[rotor].pending = true;
    }
    portEXIT_CRITICAL_ISR(&s_count_lock);
}

static void setup_index(void)
{
    if (!TOMBO_INDEX_WIRED) {
        return;
    }
    ESP_ERROR_CHECK(gpio_install_isr_service(ESP_INTR_FLAG_IRAM));
    for (int i = 0; i < (int)TOMBO_NUM_ROTORS; ++i) {
        gpio_config_t cfg = {
            .pin_bit_mask = 1ULL << tombo_gpio_index[i],
            .mode = GPIO_MODE_INPUT,
            .pull_up_en = GPIO_PULLUP_DISABLE,
            .pull_down_en = GPIO_PULLDOWN_DISABLE,
            .intr_type = GPIO_INTR_POSEDGE,
        };
        ESP_ERROR_CHECK(gpio_config(&cfg));
        ESP_ERROR_CHECK(gpio_isr_handler_add(tombo_gpio_index[i], on_index, (void *)(intptr_t)i));
    }
    s_board.index_wired = true;
}

static bool queue_frame(const struct tombo_frame *f)
{
    wire_msg_t msg;
    msg.len = (uint8_t)tombo_encode_frame(f, msg.bytes, sizeof msg.bytes);
    if (msg.len != 0 && xQueueSend(s_tx_queue, &msg, 0) != pdTRUE) {
        s_pending_flags |= TOMBO_FLAG_SAMPLE_LATE; /* UART could not keep up */
        s_tx_dropped++;
        return false;
    }
    return true;
}

/* After an overflow of the TX queue, the first frame that fits again is a TX_OVERRUN status with
 * the number of frames lost, so the station knows why its sequence numbers jumped. */
static void report_tx_overrun(uint32_t now_us)
{
    uint32_t dropped = s_tx_dropped;
    if (dropped == 0u || uxQueueSpacesAvailable(s_tx_queue) == 0u) {
        return;
    }
    struct tombo_frame st;
    portENTER_CRITICAL(&s_board_lock);
    tombo_board_status_frame(&s_board, now_us, TOMBO_STATUS_TX_OVERRUN, 0u, dropped, &st);
    portEXIT_CRITICAL(&s_board_lock);
    if (queue_frame(&st)) {
        s_tx_dropped -= dropped;
    }
}

static void set_glitch_filter(int rotor, uint16_t ppr)
{
    pcnt_glitch_filter_config_t filter = {.max_glitch_ns = tombo_glitch_ns(ppr, TOMBO_MAX_RPM)};
    ESP_ERROR_CHECK(pcnt_unit_set_glitch_filter(s_units[rotor], &filter));
}

static void setup_encoder(int rotor, uint16_t ppr)
{
    pcnt_unit_config_t unit_cfg = {
        .high_limit = TOMBO_PCNT_HIGH_LIMIT,
        .low_limit = TOMBO_PCNT_LOW_LIMIT,
    };
    ESP_ERROR_CHECK(pcnt_new_unit(&unit_cfg, &s_units[rotor]));
    set_glitch_filter(rotor, ppr);

    /* x4 decoding: both edges of both channels, direction from the other channel's level. */
    pcnt_chan_config_t a_cfg = {.edge_gpio_num = tombo_gpio_a[rotor], .level_gpio_num = tombo_gpio_b[rotor]};
    pcnt_chan_config_t b_cfg = {.edge_gpio_num = tombo_gpio_b[rotor], .level_gpio_num = tombo_gpio_a[rotor]};
    pcnt_channel_handle_t ch_a;
    pcnt_channel_handle_t ch_b;
    ESP_ERROR_CHECK(pcnt_new_channel(s_units[rotor], &a_cfg, &ch_a));
    ESP_ERROR_CHECK(pcnt_new_channel(s_units[rotor], &b_cfg, &ch_b));
    ESP_ERROR_CHECK(pcnt_channel_set_edge_action(ch_a, PCNT_CHANNEL_EDGE_ACTION_DECREASE, PCNT_CHANNEL_EDGE_ACTION_INCREASE));
    ESP_ERROR_CHECK(pcnt_channel_set_level_action(ch_a, PCNT_CHANNEL_LEVEL_ACTION_KEEP, PCNT_CHANNEL_LEVEL_ACTION_INVERSE));
    ESP_ERROR_CHECK(pcnt_channel_set_edge_action(ch_b, PCNT_CHANNEL_EDGE_ACTION_INCREASE, PCNT_CHANNEL_EDGE_ACTION_DECREASE));
    ESP_ERROR_CHECK(pcnt_channel_set_level_action(ch_b, PCNT_CHANNEL_LEVEL_ACTION_KEEP, PCNT_CHANNEL_LEVEL_ACTION_INVERSE));

    ESP_ERROR_CHECK(pcnt_unit_add_watch_point(s_units[rotor], TOMBO_PCNT_HIGH_LIMIT));
    ESP_ERROR_CHECK(pcnt_unit_add_watch_point(s_units[rotor], TOMBO_PCNT_LOW_LIMIT));
    pcnt_event_callbacks_t cbs = {.on_reach = on_watch_point};
    ESP_ERROR_CHECK(pcnt_unit_register_event_callbacks(s_units[rotor], &cbs, (void *)(intptr_t)rotor));
    ESP_ERROR_CHECK(pcnt_unit_enable(s_units[rotor]));
    ESP_ERROR_CHECK(pcnt_unit_clear_count(s_units[rotor]));
    ESP_ERROR_CHECK(pcnt_unit_start(s_units[rotor]));
    tombo_counter_init(&s_counter[rotor], TOMBO_PCNT_HIGH_LIMIT, 0, 0);
}

/* SET_PPR: the glitch filter follows the new pulse width (the unit must be stopped and disabled). */
static void apply_ppr(uint16_t ppr)
{
    for (int i = 0; i < (int)TOMBO_NUM_ROTORS; ++i) {
        ESP_ERROR_CHECK(pcnt_unit_stop(s_units[i]));
        ESP_ERROR_CHECK(pcnt_unit_disable(s_units[i]));
        set_glitch_filter(i, ppr);
        ESP_ERROR_CHECK(pcnt_unit_enable(s_units[i]));
        ESP_ERROR_CHECK(pcnt_unit_start(s_units[i]));
    }
}

static void sample_cb(void *arg)
{
    (void)arg;
    int64_t now = esp_timer_get_time();
    int32_t counts[TOMBO_NUM_ROTORS];
    uint8_t flags = 0u;
    for (int i = 0; i < (int)TOMBO_NUM_ROTORS; ++i) {
        int raw = 0;
        /* The hardware count and the resets the interrupt has seen, read together: an overflow can
         * no longer land between the read and its accumulation. */
        portENTER_CRITICAL(&s_count_lock);
        esp_err_t err = pcnt_unit_get_count(s_units[i], &raw);
        /* An index pulse since the last read: converted before this read moves the counter on. */
        tombo_index_take(&s_index, (unsigned)i, &s_counter[i], &s_latch[i]);
        s_latch[i].pending = false;
        counts[i] = tombo_counter_read(&s_counter[i], err == ESP_OK ? raw : s_counter[i].last_raw, s_resets[i]);
        portEXIT_CRITICAL(&s_count_lock);
        if (err != ESP_OK) {
            flags |= TOMBO_FLAG_ROTOR_ERROR(i);
        }
    }
    struct tombo_frame f;
    struct tombo_frame idx;
    bool send_index = false;
    portENTER_CRITICAL(&s_board_lock);
    uint16_t reads = tombo_reads_per_frame(s_board.rate_hz);
    bool send = ++s_read_index >= reads;
    if (send) {
        s_read_index = 0u;
        flags |= s_pending_flags;
        s_pending_flags = 0u;
        uint32_t period_us = 1000000u / s_board.rate_hz;
        if (s_next_deadline_us != 0 && now - s_next_deadline_us > (int64_t)(period_us / 2u)) {
            flags |= TOMBO_FLAG_SAMPLE_LATE;
        }
        s_next_deadline_us = now + period_us;
        tombo_board_counts_frame(&s_board, (uint32_t)now, counts, flags, &f);
        send_index = s_board.index_enabled;
        if (send_index) {
            tombo_board_index_frame(&s_board, (uint32_t)now, &s_index, &idx);
        }
    }
    portEXIT_CRITICAL(&s_board_lock);
    if (send) {
        report_tx_overrun((uint32_t)now);
        (void)queue_frame(&f);
        if (send_index) {
            (void)queue_frame(&idx);
        }
    }
}

static void restart_timer(uint16_t rate_hz)
{
    (void)esp_timer_stop(s_sample_timer); /* not running on the first call: that error is expected */
    s_next_deadline_us = 0;
    s_read_index = 0u;
    uint64_t read_period_us = 1000000u / ((uint32_t)rate_hz * tombo_reads_per_frame(rate_hz));
    ESP_ERROR_CHECK(esp_timer_start_periodic(s_sample_timer, read_period_us));
}

static void tx_task(void *arg)
{
    (void)arg;
    wire_msg_t msg;
    for (;;) {
        if (xQueueReceive(s_tx_queue, &msg, portMAX_DELAY) == pdTRUE) {
            uart_write_bytes(TOMBO_UART_PORT, msg.bytes, msg.len);
        }
    }
}

static void rx_task(void *arg)
{
    (void)arg;
    uint8_t frame[TOMBO_MAX_WIRE];
    size_t n = 0;
    bool overlong = false;
    uint8_t byte;
    for (;;) {
        if (uart_read_bytes(TOMBO_UART_PORT, &byte, 1, portMAX_DELAY) != 1) {
            continue;
        }
        if (byte != 0u) {
            if (n < sizeof frame) {
                frame[n++] = byte;
            } else {
                overlong = true;
            }
            continue;
        }
        if (n > 0u && !overlong) {
            struct tombo_frame reply;
            bool has_reply = false;
            portENTER_CRITICAL(&s_board_lock);
            uint16_t old_rate = s_board.rate_hz;
            uint16_t old_ppr = s_board.ppr;
            int err = tombo_board_handle_command(&s_board, frame, n, (uint32_t)esp_timer_get_time(), &reply, &has_reply);
            uint16_t new_rate = s_board.rate_hz;
            uint16_t new_ppr = s_board.ppr;
            portEXIT_CRITICAL(&s_board_lock);
            if (err != TOMBO_OK) {
                ESP_LOGW(TAG, "command rejected: error %d", err);
            }
            if (new_ppr != old_ppr) {
                apply_ppr(new_ppr);
            }
            if (new_rate != old_rate) {
                restart_timer(new_rate);
            }
            if (has_reply) {
                (void)queue_frame(&reply);
            }
        }
        n = 0;
        overlong = false;
    }
}

void app_main(void)
{
    tombo_board_init(&s_board);
    s_board.max_rate_hz = tombo_max_rate_hz(TOMBO_UART_BAUD);
    s_board.rate_hz = TOMBO_BOOT_RATE_HZ <= s_board.max_rate_hz ? TOMBO_BOOT_RATE_HZ : s_board.max_rate_hz;
    s_board.ppr = tombo_ppr_valid(TOMBO_BOOT_PPR) ? TOMBO_BOOT_PPR : TOMBO_DEFAULT_PPR;

    uart_config_t uart_cfg = {
        .baud_rate = TOMBO_UART_BAUD,
        .data_bits = UART_DATA_8_BITS,
        .parity = UART_PARITY_DISABLE,
        .stop_bits = UART_STOP_BITS_1,
        .flow_ctrl = UART_HW_FLOWCTRL_DISABLE,
        .source_clk = UART_SCLK_DEFAULT,
    };
    ESP_ERROR_CHECK(uart_driver_install(TOMBO_UART_PORT, 1024, 8192, 0, NULL, 0));
    ESP_ERROR_CHECK(uart_param_config(TOMBO_UART_PORT, &uart_cfg));

    for (int i = 0; i < (int)TOMBO_NUM_ROTORS; ++i) {
        setup_encoder(i, s_board.ppr);
    }
    setup_index();
    s_tx_queue = xQueueCreate(64, sizeof(wire_msg_t));
    xTaskCreate(tx_task, "tombo_tx", 3072, NULL, 10, NULL);
    xTaskCreate(rx_task, "tombo_rx", 3072, NULL, 9, NULL);

    struct tombo_frame hello;
    tombo_board_hello_frame(&s_board, (uint32_t)esp_timer_get_time(), &hello);
    (void)queue_frame(&hello);

    const esp_timer_create_args_t timer_args = {.callback = sample_cb, .name = "tombo_sample"};
    ESP_ERROR_CHECK(esp_timer_create(&timer_args, &s_sample_timer));
    restart_timer(s_board.rate_hz);
    ESP_LOGI(TAG, "encoder board up: %u Hz, %u PPR, %d baud", s_board.rate_hz, s_board.ppr, TOMBO_UART_BAUD);
}
