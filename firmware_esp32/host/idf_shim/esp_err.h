/* ESP-IDF v5 esp_err.h: declarations only (host shim). */
#pragma once
#include <stdint.h>
typedef int esp_err_t;
#define ESP_OK 0
#define ESP_FAIL (-1)
void _esp_error_check_failed(esp_err_t rc, const char *file, int line, const char *function, const char *expression)
    __attribute__((noreturn));
#define ESP_ERROR_CHECK(x)                                                                 \
    do {                                                                                   \
        esp_err_t err_rc_ = (x);                                                           \
        if (err_rc_ != ESP_OK) {                                                           \
            _esp_error_check_failed(err_rc_, __FILE__, __LINE__, __func__, #x);            \
        }                                                                                  \
    } while (0)
